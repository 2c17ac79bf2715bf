"""CALVIN as written by `seer-jax data convert-calvin` (builders `calvin` and `calvin_play`).

Images: `rgb_static` (200x200) and `rgb_gripper` (84x84), as the reference.
State: `robot_obs[:6]` (tcp xyz + Euler) + `robot_obs[14]` (last gripper action, +1 open); the gripper
width `robot_obs[6]` is not used (as the reference). Action: `rel_actions` (already scaled to [-1, 1],
gripper +1 open / -1 close), "fixed" scale 1. Step ids are CALVIN frame ids.
"""

from __future__ import annotations

import numpy as np

from data_pipelines.standardize.base import DatasetSpec, RawEpisode, Standardized


def _standardize(ep: RawEpisode) -> Standardized:
    obs = ep.get("steps/observation/robot_obs", (15,)).astype(np.float32)
    state = np.concatenate([obs[:, :6], np.where(obs[:, 14:15] > 0, 1.0, -1.0)], axis=-1).astype(np.float32)
    return Standardized(state=state, action=ep.get("steps/action", (7,)).astype(np.float32),
                        language=ep.text("steps/language_instruction")[:, None],
                        step=ep.get("steps/frame_id").astype(np.int64))


SPEC = DatasetSpec(
    name="calvin",
    description="CALVIN (converted by seer-jax): language segments (calvin) or play segments (calvin_play)",
    builder_names=("calvin", "calvin_*"),
    primary="steps/observation/rgb_static",
    wrist="steps/observation/rgb_gripper",
    required={"steps/observation/robot_obs": (15,), "steps/action": (7,), "steps/frame_id": (),
              "steps/language_instruction": "text"},
    standardize=_standardize,
    fixed_scale=(1.0,) * 6,
    gripper={"source": "rel_actions[6]", "open_value": 1.0, "close_value": -1.0, "note": "+1 open / -1 close"},
)
