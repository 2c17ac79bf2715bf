"""Guard on the CPU physics rate: a deep kinematic chain (a 7-link arm) steps ~500x slower in MJX on the
CPU with jax >= 0.7, so a floor far below today's rate still catches it (and keeps tests fast)."""

import time

import jax
import jax.numpy as jnp
import numpy as np

from seer_jax.envs import symbolic
from seer_jax.envs.env import get_env
from seer_jax.envs.scene import SUBSTEPS

N = 4  # the worlds count other tests use too: one compile
# Measured here: about 2,000 world-physics-steps/s on 2 shared cores; a 7-link arm gives about 30.
FLOOR = 300.0


def test_cpu_physics_rate_floor():
    env = get_env("A")
    rng = np.random.default_rng(0)
    codes = jnp.asarray(np.stack([symbolic.encode(symbolic.random_initial(rng)) for _ in range(N)]))
    st = env.reset(jax.random.split(jax.random.key(0), N), codes)
    a = jnp.asarray(rng.uniform(-1, 1, (N, 7)).astype(np.float32))
    st = jax.block_until_ready(env.step(st, a))
    best = 0.0
    for _ in range(3):  # best of three: other processes share these cores
        t = time.perf_counter()
        for _ in range(10):
            st = env.step(st, a)
        jax.block_until_ready(st)
        best = max(best, N * 10 * SUBSTEPS / (time.perf_counter() - t))
    assert best > FLOOR, f"{best:.0f} world-physics-steps/s: is a deep kinematic chain back in the scene?"
