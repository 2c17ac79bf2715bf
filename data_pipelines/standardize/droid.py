"""DROID 1.0.1 (`droid`, `droid_100`): Franka + Robotiq, 15 Hz, three 180x320 cameras.

Images: primary `exterior_image_1_left`, wrist `wrist_image_left` (as the reference).
State: `observation/cartesian_position` (xyz + extrinsic-xyz Euler, as logged) + gripper open state
(+1 if `observation/gripper_position` < 13/255, the reference's threshold; DROID's 0 = open, 1 = closed).
The reference computes the state pose by Franka forward kinematics to the flange instead; the logged pose
is the controller's end-effector frame, the frame of the action targets below.

Action (the reference's delta-EEF in the previous target's frame): with T_t the absolute target pose
`action_dict/cartesian_position[t]` and T_{-1} the observed pose at step 0,
    delta_t = inv(T_{t-1}) @ T_t  ->  (R_{t-1}^T (p_t - p_{t-1}),  euler(R_{t-1}^T R_t)).
The "fixed" normalization divides position by 0.02 and orientation by 0.05 (reference; no clipping).
Gripper: `droid` uses the commanded `action_dict/gripper_position` g (0 open, 1 closed) as 1 - 2g (+1 open);
`droid_reference` derives it as the reference does from the *observed* gripper position: rising (closing)
-> -1, falling -> +1, unchanged -> previous, first step -> +1.
Episodes are kept only when `episode_metadata/file_path` contains "success" (the reference's filter).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from data_pipelines.rotations import relative_pose
from data_pipelines.standardize.base import DatasetSpec, RawEpisode, Standardized, binary_open
from data_pipelines.tf_setup import tf

LANG_KEYS = ("steps/language_instruction", "steps/language_instruction_2", "steps/language_instruction_3")
OPEN_BELOW = 13.0 / 255.0


def delta_actions(obs_pose: np.ndarray, target_pose: np.ndarray) -> np.ndarray:
    """(T, 6) observed and target poses -> (T, 6) deltas of each target in the previous target's frame."""
    prev = np.concatenate([obs_pose[:1], target_pose[:-1]], axis=0)
    dpos, deul = relative_pose(prev[:, :3], prev[:, 3:], target_pose[:, :3], target_pose[:, 3:])
    return np.concatenate([dpos, deul], axis=-1)


def reference_gripper(observed: np.ndarray) -> np.ndarray:
    """The reference's gripper command from observed positions (+1 open / -1 close)."""
    g = np.asarray(observed, np.float64).reshape(-1)
    out = np.empty(g.shape, np.float32)
    out[0] = 1.0
    for t in range(1, len(g)):
        out[t] = -1.0 if g[t] > g[t - 1] else (1.0 if g[t] < g[t - 1] else out[t - 1])
    return out


def _standardize(ep: RawEpisode, gripper: str) -> Standardized:
    obs = ep.get("steps/observation/cartesian_position", (6,)).astype(np.float64)
    tgt = ep.get("steps/action_dict/cartesian_position", (6,)).astype(np.float64)
    obs_grip = ep.get("steps/observation/gripper_position", (1,))[:, 0]
    if gripper == "commanded":
        g = 1.0 - 2.0 * np.clip(ep.get("steps/action_dict/gripper_position", (1,))[:, 0], 0.0, 1.0)
    else:
        g = reference_gripper(obs_grip)
    action = np.concatenate([delta_actions(obs, tgt), g[:, None]], axis=-1).astype(np.float32)
    state = np.concatenate([obs, binary_open(obs_grip, OPEN_BELOW)[:, None]], axis=-1).astype(np.float32)
    language = np.stack([ep.text(k) for k in LANG_KEYS], axis=-1)
    return Standardized(state=state, action=action, language=language)


def _keep(episode) -> "tf.Tensor":
    return tf.strings.regex_full_match(episode["episode_metadata"]["file_path"], ".*success.*")


SPEC = DatasetSpec(
    name="droid",
    description="DROID 1.0.1; delta-EEF actions in the previous target's frame, commanded gripper",
    builder_names=("droid", "droid_100", "droid_*"),
    primary="steps/observation/exterior_image_1_left",
    wrist="steps/observation/wrist_image_left",
    required={
        "steps/observation/cartesian_position": (6,), "steps/observation/gripper_position": (1,),
        "steps/action_dict/cartesian_position": (6,), "steps/action_dict/gripper_position": (1,),
        **{k: "text" for k in LANG_KEYS}, "episode_metadata/file_path": "text",
    },
    standardize=lambda ep: _standardize(ep, "commanded"),
    fixed_scale=(1 / 0.02,) * 3 + (1 / 0.05,) * 3,
    gripper={"source": "action_dict/gripper_position", "open_value": 0.0, "close_value": 1.0,
             "note": "DROID gripper_position: 0 = open, 1 = closed; internal = 1 - 2 * g"},
    keep=_keep,
    keep_reason="episode_metadata/file_path does not contain 'success'",
    conventions={"action": "inv(T_prev_target) @ T_target (step 0: observed pose), xyz + euler xyz",
                 "state": "observation/cartesian_position + (+1 if gripper_position < 13/255 else -1)"},
)

REFERENCE_SPEC = replace(
    SPEC, name="droid_reference", builder_names=(),
    description="DROID 1.0.1 with the reference's gripper command derived from observed gripper changes",
    standardize=lambda ep: _standardize(ep, "reference"),
    gripper={**SPEC.gripper, "source": "observation/gripper_position changes (reference)"},
)
