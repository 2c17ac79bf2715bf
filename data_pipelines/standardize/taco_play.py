"""TACO-Play (`taco_play`): Franka in a CALVIN-like play kitchen, `rgb_static` and `rgb_gripper`.

Action: `action/rel_actions_world` (CALVIN's scaled relative world-frame action: pos and orn already in
[-1, 1], gripper +1 open / -1 close), "fixed" scale 1.
State: `robot_obs[:6]` (tcp xyz + Euler) + `robot_obs[14]` (last gripper action, +1 open), as CALVIN.
Language: `observation/natural_language_instruction`.
"""

from __future__ import annotations

import numpy as np

from data_pipelines.standardize.base import DatasetSpec, RawEpisode, Standardized


def _standardize(ep: RawEpisode) -> Standardized:
    a = ep.get("steps/action/rel_actions_world", (7,)).astype(np.float32)
    obs = ep.get("steps/observation/robot_obs", (15,)).astype(np.float32)
    state = np.concatenate([obs[:, :6], np.where(obs[:, 14:15] > 0, 1.0, -1.0)], axis=-1).astype(np.float32)
    lang = ep.text("steps/observation/natural_language_instruction")[:, None]
    return Standardized(state=state, action=a, language=lang)


SPEC = DatasetSpec(
    name="taco_play",
    description="TACO-Play (OXE taco_play)",
    builder_names=("taco_play",),
    primary="steps/observation/rgb_static",
    wrist="steps/observation/rgb_gripper",
    required={"steps/action/rel_actions_world": (7,), "steps/observation/robot_obs": (15,),
              "steps/observation/natural_language_instruction": "text"},
    standardize=_standardize,
    fixed_scale=(1.0,) * 6,
    gripper={"source": "action/rel_actions_world[6]", "open_value": 1.0, "close_value": -1.0,
             "note": "+1 open / -1 close, as CALVIN"},
)
