"""Every scripted expert solves its task; every detector fires on its own task only and stays silent
under a no-op policy. One batched run covers all tasks (one world per task, variant A)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from seer_jax.envs import symbolic
from seer_jax.envs.env import get_env
from seer_jax.envs.experts import get_expert, task_ids
from seer_jax.envs.rollout import run_subtasks
from seer_jax.envs.tasks import TASKS, task_id

MAX_STEPS = 360


def _starts(seed):
    rng = np.random.default_rng(seed)
    starts = [symbolic.setup_for(t, rng) for t in TASKS]
    return np.stack([symbolic.encode(s0) for s0, _ in starts]), [pre for _, pre in starts]


@functools.lru_cache(maxsize=None)
def expert_run(seed=0):
    """(success per task, fired detectors (T, T) at the end, steps) of one expert run per task."""
    env = get_env("A")
    expert = get_expert(env)
    codes, setups = _starts(seed)
    n = len(TASKS)
    key = jax.random.key(seed)
    state = env.reset(jax.random.split(key, n), jnp.asarray(codes))
    need = np.array([bool(p) for p in setups])
    setup_ids = np.array([task_id(p[0]) if p else 0 for p in setups], np.int32)
    state, setup_ok, _, key = run_subtasks(env, expert, state, setup_ids, need, MAX_STEPS, key)
    assert setup_ok[need].all(), [TASKS[i] for i in np.flatnonzero(need & ~setup_ok)]
    start = env.scene_state(state)
    state, ok, steps, key = run_subtasks(env, expert, state, task_ids(TASKS), np.ones(n, bool), MAX_STEPS, key)
    fired = np.asarray(env.success_all(start, env.scene_state(state)))
    return ok, fired, steps, start, state


def test_every_expert_solves_its_task():
    ok, _, steps, _, _ = expert_run()
    failed = [TASKS[i] for i in np.flatnonzero(~ok)]
    assert not failed, f"experts failed: {failed}"
    assert (steps < MAX_STEPS).all() and (steps > 5).all()


# Detectors that honestly also hold after another task's expert run.
_ALSO = {
    # Turning the LED on or off needs one button press each: the same motion.
}


def test_each_detector_fires_only_for_its_task():
    _, fired, _, _, _ = expert_run()
    for i, t in enumerate(TASKS):
        others = [TASKS[j] for j in np.flatnonzero(fired[i]) if j != i and TASKS[j] not in _ALSO.get(t, ())]
        assert fired[i, i], t
        assert not others, f"after the expert did {t!r}, these detectors also fired: {others}"


def test_detectors_silent_under_noop():
    env = get_env("A")
    codes, _ = _starts(1)
    n = len(codes)
    state = env.reset(jax.random.split(jax.random.key(1), n), jnp.asarray(codes))
    start = env.scene_state(state)
    still = jnp.zeros((n, 7)).at[:, 6].set(1.0)
    for _ in range(40):
        state = env.step(state, still)
        fired = np.asarray(env.success_all(start, env.scene_state(state)))
        assert not fired.any(), [TASKS[j] for j in np.flatnonzero(fired.any(0))]


@pytest.mark.parametrize("seed", [0])
def test_episode_is_deterministic_per_seed(seed):
    env = get_env("A")
    codes, _ = _starts(2)
    codes = jnp.asarray(codes[:4])
    keys = jax.random.split(jax.random.key(seed), 4)
    acts = jnp.asarray(np.random.default_rng(seed).uniform(-1, 1, (10, 4, 7)).astype(np.float32))

    def roll(keys):
        st = env.reset(keys, codes)
        for a in acts:
            st = env.step(st, a)
        return np.asarray(env.observe(st)[1])

    a, b = roll(keys), roll(keys)
    np.testing.assert_array_equal(a, b)
    c = roll(jax.random.split(jax.random.key(seed + 1), 4))
    assert np.abs(a - c).max() > 1e-3
