"""Our MJX playtable demonstrations (`seer_jax.envs.build_data`).

Images: `rgb_static` and `rgb_gripper`. State: `robot_obs` (7: EEF xyz, Euler xyz, gripper +1 open /
-1 closed) as written. Action: the 7-d relative action in [-1, 1], gripper +1 open / -1 close, "fixed"
scale 1. Language: `language_instruction` ("" for play episodes).
"""

from __future__ import annotations

import numpy as np

from data_pipelines.standardize.base import DatasetSpec, RawEpisode, Standardized


def _standardize(ep: RawEpisode) -> Standardized:
    return Standardized(state=ep.get("steps/observation/robot_obs", (7,)).astype(np.float32),
                        action=ep.get("steps/action", (7,)).astype(np.float32),
                        language=ep.text("steps/language_instruction")[:, None])


SPEC = DatasetSpec(
    name="sim",
    description="MJX playtable demonstrations",
    builder_names=("playtable", "playtable_*", "mjx_*", "sim", "sim_*"),
    primary="steps/observation/rgb_static",
    wrist="steps/observation/rgb_gripper",
    required={"steps/observation/robot_obs": (7,), "steps/observation/scene_obs": (None,),
              "steps/action": (7,), "steps/language_instruction": "text"},
    standardize=_standardize,
    fixed_scale=(1.0,) * 6,
    gripper={"source": "action[6]", "open_value": 1.0, "close_value": -1.0, "note": "+1 open / -1 close"},
)
