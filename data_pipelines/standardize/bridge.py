"""BridgeData V2 in OXE (`bridge_dataset`, `bridge`): WidowX, 5 Hz, `image_0` .. `image_3`, no wrist camera.

Images: primary `image_0`; no wrist view (fed as black frames).
Action: `action[:6]` (delta xyz and delta roll/pitch/yaw as logged), gripper `action[6]` in [0, 1] with
1 = open, mapped to 2g - 1. "Fixed" scaling: the reference's default OXE scaling (1/0.02, 1/0.05).
State: `observation/state[:6]` (xyz + roll/pitch/yaw) and the gripper open state taken from the previous
step's gripper command (step 0: its own), since the logged gripper state is a continuous opening.
Language: step-level `language_instruction`.
"""

from __future__ import annotations

import numpy as np

from data_pipelines.standardize.base import DatasetSpec, RawEpisode, Standardized, previous_command_state


def _standardize(ep: RawEpisode) -> Standardized:
    a = ep.get("steps/action", (7,)).astype(np.float32)
    s = ep.get("steps/observation/state", (7,)).astype(np.float32)
    g = 2.0 * np.clip(a[:, 6], 0.0, 1.0) - 1.0
    action = np.concatenate([a[:, :6], g[:, None]], axis=-1).astype(np.float32)
    state = np.concatenate([s[:, :6], previous_command_state(g)[:, None]], axis=-1).astype(np.float32)
    return Standardized(state=state, action=action, language=ep.text("steps/language_instruction")[:, None])


SPEC = DatasetSpec(
    name="bridge",
    description="BridgeData V2 (OXE bridge_dataset)",
    builder_names=("bridge_dataset", "bridge", "bridge_*"),
    primary="steps/observation/image_0",
    wrist=None,
    required={"steps/observation/state": (7,), "steps/action": (7,), "steps/language_instruction": "text"},
    standardize=_standardize,
    fixed_scale=(1 / 0.02,) * 3 + (1 / 0.05,) * 3,
    gripper={"source": "action[6]", "open_value": 1.0, "close_value": 0.0,
             "note": "bridge gripper action in [0, 1], 1 = open; internal = 2g - 1"},
)
