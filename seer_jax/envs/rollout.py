"""Batched expert rollouts: run one subtask per world until success or a step limit, optionally recording.

`run_subtasks` is the loop the data builder and the play generator share: every world gets a task id (or
`EXPLORE`, random motion), the expert plans it from the privileged scene, and the detector of that task
decides success. `Recording` keeps what an RLDS step needs (robot/scene observations, actions, and the
positions to render the cameras from), per world, for the steps each world was active.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from seer_jax.envs import symbolic
from seer_jax.envs.env import EnvState, PlayTableEnv, SceneState, get_env
from seer_jax.envs.experts import EXPLORE, ScriptedExpert, get_expert
from seer_jax.envs.tasks import COLORS, TASKS, Furniture, Predicates


@dataclass
class Recording:
    """Per-world lists of per-step arrays: robot_obs, scene_obs, action, qpos, mocap_pos."""

    n: int
    steps: list[dict[str, list[np.ndarray]]] = field(default_factory=list)

    def __post_init__(self):
        self.steps = [{k: [] for k in ("robot_obs", "scene_obs", "action", "qpos", "mocap_pos")}
                      for _ in range(self.n)]

    def add(self, env: PlayTableEnv, state: EnvState, actions: np.ndarray, active: np.ndarray):
        robot, scene = (np.asarray(x) for x in env.observe(state))
        qpos, mocap = np.asarray(state.data.qpos), np.asarray(state.data.mocap_pos)
        for i in np.flatnonzero(active):
            s = self.steps[i]
            s["robot_obs"].append(robot[i])
            s["scene_obs"].append(scene[i])
            s["action"].append(actions[i])
            s["qpos"].append(qpos[i])
            s["mocap_pos"].append(mocap[i])

    def length(self, i: int) -> int:
        return len(self.steps[i]["action"])

    def arrays(self, i: int) -> dict[str, np.ndarray]:
        return {k: np.stack(v) for k, v in self.steps[i].items()}


def run_subtasks(env: PlayTableEnv, expert: ScriptedExpert, state: EnvState, task_ids: np.ndarray,
                 active: np.ndarray, max_steps: int, key: jax.Array, recording: Recording | None = None):
    """Run task `task_ids[i]` in every active world; returns (state, success (N,), steps (N,), key).

    A world stops at its first success (its last recorded step is the one that achieved it) or after
    `max_steps`; a plan that runs out before its detector fires is planned again; inactive worlds are
    stepped with a still gripper and not recorded. `EXPLORE` worlds run
    their random-motion plan to its end and count as successful.
    """
    n = len(task_ids)
    active = np.asarray(active, bool).copy()
    scene = env.scene_state(state)
    start = scene
    key, k = jax.random.split(key)
    plan_ids = jnp.asarray(task_ids, jnp.int32)
    est = expert.start(scene, plan_ids, jax.random.split(k, n))
    success = np.zeros(n, bool)
    steps = np.zeros(n, np.int64)
    explore = np.asarray(task_ids) == EXPLORE
    det_ids = np.where(explore, 0, task_ids)
    for _ in range(max_steps):
        if not active.any():
            break
        key, k, kr = jax.random.split(key, 3)
        est = expert.replan(est, scene, plan_ids, kr, np.asarray(expert.finished(est)) & active & ~explore)
        est, a = expert.act(est, scene, jax.random.split(k, n))
        a = np.asarray(a)
        a = np.where(active[:, None], a, np.concatenate([np.zeros((n, 6), np.float32), a[:, 6:]], axis=1))
        if recording is not None:
            recording.add(env, state, a, active)
        state = env.step(state, jnp.asarray(a))
        scene = env.scene_state(state)
        steps += active
        ok = np.asarray(env.success_all(start, scene))[np.arange(n), det_ids]
        ok = np.where(explore, np.asarray(expert.finished(est)), ok) & active
        success |= ok
        active &= ~ok
    return state, success, steps, key


def observe_symbolic(env: PlayTableEnv, scene: SceneState) -> list[dict | None]:
    """The symbolic state of each world read from the simulation (None where a block is nowhere known)."""
    pred = _PREDICATES(env.furniture, scene)
    pred = jax.tree_util.tree_map(np.asarray, pred)
    out = []
    for i in range(len(pred["desk"])):
        s = {"drawer": "open" if pred["drawer"][i] > 0.08 else "closed",
             "slider": "right" if pred["slider"][i] > 0.14 else "left",
             "lightbulb": int(pred["lights"][i, 0] > 0.5), "led": int(pred["lights"][i, 1] > 0.5)}
        ok = True
        for b, c in enumerate(COLORS):
            if pred["grasped"][i, b]:
                s[c] = "grasped"
            elif pred["stacked"][i, b].any():
                s[c] = "stacked_top"
            elif pred["stacked"][i, :, b].any():
                s[c] = "stacked_bottom"
            elif pred["desk"][i, b]:
                s[c] = "table"
            elif pred["drawer_in"][i, b]:
                s[c] = "drawer"
            elif pred["slider_in"][i, b]:
                s[c] = "slider_left" if pred["block_x"][i, b] < env.furniture.cabinet_x else "slider_right"
            else:
                ok = False
        out.append(s if ok else None)
    return out


def clear_caches() -> None:
    """Drop the process-wide environments and experts (`get_env`, `get_expert`), e.g. between the variants of
    a long build; the compiled code they run is shared by every variant and stays."""
    get_expert.cache_clear()
    get_env.cache_clear()


def _predicates(f: Furniture, s: SceneState) -> dict:
    p = Predicates(f, s)
    return {"desk": p.on_desk(), "drawer_in": p.in_drawer(), "slider_in": p.in_slider(), "grasped": p.grasped(),
            "stacked": p.stacked(), "drawer": s.drawer, "slider": s.slider, "lights": s.lights,
            "block_x": s.block_pos[:, 0]}


_PREDICATES = jax.jit(lambda f, s: jax.vmap(functools.partial(_predicates, f))(s))


def random_valid_task(rng: np.random.Generator, s: dict | None) -> int:
    """A task valid in symbolic state `s` (EXPLORE when none is, or when the state is unknown)."""
    if s is None:
        return EXPLORE
    options = symbolic.valid_tasks(s)
    return TASKS.index(options[int(rng.integers(len(options)))]) if options else EXPLORE
