"""Every variant runs one compiled environment and expert: the layout enters as data (`WorldParams`), and the
compiled code reads each variant's own furniture, not the first variant's."""

import jax
import jax.numpy as jnp
import numpy as np

from seer_jax.envs import env as E
from seer_jax.envs import experts as X
from seer_jax.envs import symbolic
from seer_jax.envs.env import get_env
from seer_jax.envs.experts import get_expert, task_ids


def test_variants_share_one_structure():
    ref = jax.tree_util.tree_structure(E.PlayTableEnv("A").params)
    for v in ["B", "C", "D"] + [f"R{i}" for i in range(60)]:
        assert jax.tree_util.tree_structure(E.PlayTableEnv(v).params) == ref, v


def test_a_second_variant_compiles_nothing_and_uses_its_own_furniture():
    # All three blocks in the drawer, drawer open: their x sits around each variant's drawer.
    code = symbolic.encode({"red": "drawer", "blue": "drawer", "pink": "drawer", "drawer": "open", "slider": "left",
                            "lightbulb": 1, "led": 0})
    codes = jnp.asarray(np.stack([code, code]))
    sizes = []
    for v in ("A", "R4"):
        env = get_env(v)
        expert = get_expert(env)
        state = env.reset(jax.random.split(jax.random.key(0), 2), codes)
        scene = env.scene_state(state)
        est = expert.start(scene, jnp.asarray(task_ids(["close_drawer"] * 2)), jax.random.split(jax.random.key(1), 2))
        for _ in range(3):
            est, a = expert.act(est, scene, jax.random.split(jax.random.key(2), 2))
            state = env.step(state, a)
            scene = env.scene_state(state)
        fx = env.furniture.drawer_x
        x = np.asarray(scene.block_pos[:, :, 0])
        np.testing.assert_allclose(x.mean(axis=1), fx, atol=0.02)  # blocks at -7, 0, +7 cm (+- 1 cm) about it
        plan, n = np.asarray(est.plan), np.asarray(est.n)
        assert all(np.any(np.abs(plan[i, :n[i], 0] - fx) < 1e-5) for i in range(2))  # the expert aims at it
        lights = np.asarray(state.data.mocap_pos[:, env.layout.mocap_lightbulb])
        np.testing.assert_allclose(lights[0], np.asarray(env.params.lights[0]), atol=1e-6)  # this variant's bulb
        assert np.asarray(env.finite(state)).all()
        sizes.append([f._cache_size() for f in (E._RESET, E._STEP, E._SCENE, X._START, X._ACT)])
    assert abs(get_env("A").furniture.drawer_x - get_env("R4").furniture.drawer_x) > 0.2
    assert sizes[1] == sizes[0], f"the second variant compiled again: {sizes}"
