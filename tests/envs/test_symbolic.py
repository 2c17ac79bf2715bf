"""Tasks, paraphrases, symbolic chains, and resets that realise a symbolic initial condition."""

import jax
import jax.numpy as jnp
import numpy as np

from seer_jax.envs import symbolic
from seer_jax.envs.env import get_env
from seer_jax.envs.rollout import observe_symbolic
from seer_jax.envs.tasks import PARAPHRASES, TASKS


def test_task_vocabulary():
    assert len(TASKS) >= 16 and len(set(TASKS)) == len(TASKS)
    for t, options in PARAPHRASES.items():
        assert len(options) >= 3 and len(set(options)) == len(options), t
    every = [p for ps in PARAPHRASES.values() for p in ps]
    assert len(set(every)) == len(every), "two tasks share an instruction"


def test_chains_are_valid_and_seeded():
    rng = np.random.default_rng(3)
    for _ in range(200):
        s, chain = symbolic.sample_chain(rng)
        assert len(chain) == 5 and len(set(chain)) == 5
        for t in chain:
            s = symbolic.apply(s, t)
            assert s is not None, chain
    a = [symbolic.sample_chain(np.random.default_rng(7)) for _ in range(3)]
    b = [symbolic.sample_chain(np.random.default_rng(7)) for _ in range(3)]
    assert a == b


def test_preconditions_block_invalid_tasks():
    s = {"red": "table", "blue": "drawer", "pink": "slider_left", "drawer": "closed", "slider": "left",
         "lightbulb": 0, "led": 1}
    assert symbolic.apply(s, "close_drawer") is None
    assert symbolic.apply(s, "lift_blue_block_drawer") is None  # drawer closed
    assert symbolic.apply(s, "lift_pink_block_slider") is None  # the door covers the left half
    assert symbolic.apply(s, "place_in_drawer") is None  # nothing in hand
    assert symbolic.apply(s, "turn_on_led") is None
    held = symbolic.apply(s, "lift_red_block_table")
    assert held["red"] == "grasped" and symbolic.apply(held, "open_drawer") is None
    assert symbolic.apply(held, "stack_block") is None  # no other block on the table


def test_reset_realises_the_symbolic_state():
    env = get_env("A")
    rng = np.random.default_rng(0)
    states = [symbolic.random_initial(rng) for _ in range(8)]
    codes = jnp.asarray(np.stack([symbolic.encode(s) for s in states]))
    st = env.reset(jax.random.split(jax.random.key(0), 8), codes)
    seen = observe_symbolic(env, env.scene_state(st))
    assert seen == states


def test_reset_puts_no_block_inside_furniture():
    # Before the drawer's walls were allowed for, a yawed outer block started up to 8 mm inside one in 12 of
    # these 256 initial states; the contact shot it out spinning, and in a few worlds the simulation went NaN.
    import mujoco

    env = get_env("D")
    rng = np.random.default_rng(0)
    states = [symbolic.random_initial(rng) for _ in range(256)]
    st = env.reset(jax.random.split(jax.random.key(1), 256), jnp.asarray(np.stack([symbolic.encode(s) for s in states])))
    qpos = np.asarray(st.data.qpos)
    d = mujoco.MjData(env.model)
    worst = 0.0
    for q in qpos:
        d.qpos[:] = q
        mujoco.mj_forward(env.model, d)
        worst = min([worst, *(c.dist for c in d.contact[:d.ncon])])
    assert worst > -0.001, f"a reset starts with {-worst * 1000:.1f} mm of penetration"
    assert sum(s["red"] == "drawer" or s["pink"] == "drawer" for s in states) > 20  # the case was drawn
