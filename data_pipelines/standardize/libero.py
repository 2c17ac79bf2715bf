"""LIBERO as written by `seer-jax data convert-libero` (builders `libero_10`, `libero_90`, `libero_*`).

Images: `image` (agentview) and `wrist_image` (eye in hand), 128x128, not flipped (as the reference).
State: `ee_pos` + `ee_euler` (true Euler by default; the converter's --reference-orientation stores the
reference's axis-angle-read-as-Euler instead) + gripper open state from the previous step's command
(step 0: its own; the reference's `gripper_state`). Fingers (gripper_width models): `gripper_states` (2).
Action: LIBERO's OSC action, arm already in [-1, 1] ("fixed" scale 1); its gripper is -1 = open,
+1 = close (the opposite of CALVIN), so internal = -action[6].
"""

from __future__ import annotations

import numpy as np

from data_pipelines.standardize.base import DatasetSpec, RawEpisode, Standardized, previous_command_state


def _standardize(ep: RawEpisode) -> Standardized:
    a = ep.get("steps/action", (7,)).astype(np.float32)
    g = -a[:, 6]
    pos = ep.get("steps/observation/ee_pos", (3,))
    eul = ep.get("steps/observation/ee_euler", (3,))
    state = np.concatenate([pos, eul, previous_command_state(g)[:, None]], axis=-1).astype(np.float32)
    action = np.concatenate([a[:, :6], g[:, None]], axis=-1).astype(np.float32)
    fingers = ep.get("steps/observation/gripper_states", (2,)).astype(np.float32)
    return Standardized(state=state, action=action, fingers=fingers,
                        language=ep.text("steps/language_instruction")[:, None])


SPEC = DatasetSpec(
    name="libero",
    description="LIBERO (converted by seer-jax)",
    builder_names=("libero", "libero_*"),
    primary="steps/observation/image",
    wrist="steps/observation/wrist_image",
    required={"steps/action": (7,), "steps/observation/ee_pos": (3,), "steps/observation/ee_euler": (3,),
              "steps/observation/gripper_states": (2,), "steps/language_instruction": "text"},
    standardize=_standardize,
    fixed_scale=(1.0,) * 6,
    gripper={"source": "action[6]", "open_value": -1.0, "close_value": 1.0, "note": "LIBERO: -1 open, +1 close"},
)
