"""RT-1 / Fractal (`fractal20220817_data`): Google robot, 3 Hz, one 256x320 `image`, no wrist camera.

Images: primary `observation/image`; no wrist view (black frames).
Action: `action/world_vector` (3) + `action/rotation_delta` (3) as logged ("fixed" scale 1: the reference
has no value for this set; prefer q01_q99). Gripper: `action/gripper_closedness_action` is relative
(+1 close, -1 open, 0 keep; |a| <= 0.1 counts as keep); it is turned into the absolute open state
(+1 open) by `relative_to_absolute_gripper`.
State: `observation/base_pose_tool_reached` xyz + quaternion (x, y, z, w) -> Euler, and the gripper open
state from `observation/gripper_closed` (+1 when < 0.5).
Language: `observation/natural_language_instruction`.
"""

from __future__ import annotations

import numpy as np

from data_pipelines.rotations import quat_to_euler
from data_pipelines.standardize.base import (DatasetSpec, RawEpisode, Standardized, binary_open,
                                             relative_to_absolute_gripper)


def _standardize(ep: RawEpisode) -> Standardized:
    wv = ep.get("steps/action/world_vector", (3,))
    rd = ep.get("steps/action/rotation_delta", (3,))
    g = relative_to_absolute_gripper(ep.get("steps/action/gripper_closedness_action", (1,))[:, 0])
    action = np.concatenate([wv, rd, g[:, None]], axis=-1).astype(np.float32)
    pose = ep.get("steps/observation/base_pose_tool_reached", (7,)).astype(np.float64)
    closed = ep.get("steps/observation/gripper_closed", (1,))[:, 0]
    state = np.concatenate([pose[:, :3], quat_to_euler(pose[:, 3:]), binary_open(closed, 0.5)[:, None]],
                           axis=-1).astype(np.float32)
    lang = ep.text("steps/observation/natural_language_instruction")[:, None]
    return Standardized(state=state, action=action, language=lang)


SPEC = DatasetSpec(
    name="fractal",
    description="RT-1 robot data (OXE fractal20220817_data)",
    builder_names=("fractal20220817_data", "fractal*"),
    primary="steps/observation/image",
    wrist=None,
    required={"steps/action/world_vector": (3,), "steps/action/rotation_delta": (3,),
              "steps/action/gripper_closedness_action": (1,), "steps/observation/base_pose_tool_reached": (7,),
              "steps/observation/gripper_closed": (1,),
              "steps/observation/natural_language_instruction": "text"},
    standardize=_standardize,
    fixed_scale=(1.0,) * 6,
    gripper={"source": "action/gripper_closedness_action (relative)", "open_value": -1.0, "close_value": 1.0,
             "note": "relative command: +1 close, -1 open; the policy's absolute target maps to these"},
)
