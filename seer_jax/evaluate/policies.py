"""The policy interface of batched simulation evaluation, and the two built-in policies.

A policy drives N worlds at once. The evaluation loop calls `reset(done_mask)` when the worlds in
`done_mask` (N,) bool start a new subtask (or a new chain), and `step(obs) -> actions (N, 7)` every
control step, with

    obs = {"rgb_static": (N, S, S, 3) uint8, "rgb_gripper": (N, S, S, 3) uint8,
           "state": (N, 7) float32 (TCP xyz, Euler xyz, gripper +1 open / -1 closed),
           "instruction": list of N str,
           "privileged": {"scene": SceneState (batched), "task_id": (N,) int32}}

Images are rendered only for policies whose `needs_images` is true (the default when absent), and
`privileged` is given only to policies whose `needs_privileged` is true (the scripted expert).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np

from seer_jax.envs.env import PlayTableEnv
from seer_jax.envs.experts import ExpertConfig, get_expert


@runtime_checkable
class Policy(Protocol):
    def reset(self, done_mask: np.ndarray) -> None: ...

    def step(self, obs: dict) -> np.ndarray: ...


class NoopPolicy:
    """Does nothing: no motion, the gripper stays as it is. The floor of every metric."""

    needs_images = False

    def reset(self, done_mask: np.ndarray) -> None:
        pass

    def step(self, obs: dict) -> np.ndarray:
        state = np.asarray(obs["state"])
        a = np.zeros((state.shape[0], 7), np.float32)
        a[:, 6] = np.where(state[:, 6] > 0, 1.0, -1.0)
        return a


class ExpertPolicy:
    """The scripted experts, run from privileged state through the same loop as any policy."""

    needs_images = False
    needs_privileged = True

    def __init__(self, env: PlayTableEnv, config: ExpertConfig = ExpertConfig(), seed: int = 0):
        self.expert = get_expert(env, config)
        self._key = jax.random.key(seed)
        self._state = None
        self._replan: np.ndarray | None = None

    def reset(self, done_mask: np.ndarray) -> None:
        m = np.asarray(done_mask, bool)
        self._replan = m.copy() if self._replan is None or self._replan.shape != m.shape else self._replan | m

    def step(self, obs: dict) -> np.ndarray:
        priv = obs.get("privileged")
        if priv is None:
            raise ValueError("the expert policy needs obs['privileged'] (scene state and task ids)")
        scene, task = priv["scene"], jnp.asarray(priv["task_id"], jnp.int32)
        n = int(task.shape[0])
        self._key, k = jax.random.split(self._key)
        if self._state is None or self._state.n.shape != (n,):
            self._state = self.expert.start(scene, task, jax.random.split(k, n))
        else:
            # New subtasks, and retries where a plan ran out before its detector fired.
            fresh = self._replan if self._replan is not None and self._replan.shape == (n,) else np.ones(n, bool)
            self._state = self.expert.replan(self._state, scene, task, k,
                                             fresh | np.asarray(self.expert.finished(self._state)))
        self._replan = np.zeros(n, bool)
        self._key, k = jax.random.split(self._key)
        self._state, a = self.expert.act(self._state, scene, jax.random.split(k, n))
        return np.asarray(a)


def make_policy(name: str, env: PlayTableEnv, seed: int = 0, expert: ExpertConfig = ExpertConfig()):
    """A built-in policy by name: "expert" or "noop"."""
    if name == "expert":
        return ExpertPolicy(env, expert, seed)
    if name == "noop":
        return NoopPolicy()
    raise ValueError(f"unknown built-in policy {name!r}; expected 'expert' or 'noop'")


def load_policy(checkpoint: str, num_worlds: int, export: bool = False, **kwargs) -> Policy:
    """A Seer policy for `num_worlds` worlds from a training checkpoint, or from an export directory (`export`)."""
    if export:
        from seer_jax.export.reader import load_export

        return load_export(checkpoint, **kwargs).policy(num_worlds)
    from seer_jax.policy import Policy as SeerPolicy

    return SeerPolicy.from_checkpoint(checkpoint, num_worlds=num_worlds, **kwargs)
