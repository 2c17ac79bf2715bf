"""Chained expert play: random start poses are valid and varied, the experts succeed from them, a chain's
subtasks follow each other without a reset, and hindsight labels name the detector that fired, also
when the expert did something other than what it was asked (variant A)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from seer_jax.envs import env as E
from seer_jax.envs import symbolic
from seer_jax.envs.chained import ARTICULATED, Segment, label_windows, run_chains
from seer_jax.envs.env import get_env
from seer_jax.envs.experts import get_expert
from seer_jax.envs.rollout import Recording, run_subtasks
from seer_jax.envs.tasks import TASKS, task_id

LIGHTS_OFF = {"drawer": "closed", "slider": "left", "lightbulb": 0, "led": 0, "red": "table", "blue": "table",
              "pink": "drawer"}


def _codes(n, seed=0):
    rng = np.random.default_rng(seed)
    return jnp.asarray(np.stack([symbolic.encode(symbolic.random_initial(rng)) for _ in range(n)]))


def test_random_starts_are_collision_free_and_varied():
    env = get_env("A")
    n = 48
    keys, codes = jax.random.split(jax.random.key(0), n), _codes(n)
    mask = np.arange(n) % 4 != 0  # every fourth world starts at home
    st = env.reset(keys, codes, random_start=mask)
    home = env.reset(keys, codes)
    robot, scene = (np.asarray(x) for x in env.observe(st))
    robot_h, scene_h = (np.asarray(x) for x in env.observe(home))
    # Only the gripper differs from the home start; home worlds are the home start exactly.
    np.testing.assert_array_equal(scene, scene_h)
    np.testing.assert_array_equal(robot[~mask], robot_h[~mask])
    r = robot[mask]
    assert (r[:, :3] >= E.START_LO - 1e-3).all() and (r[:, :3] <= E.START_HI + 1e-3).all()
    assert r[:, 0].std() > 0.15 and r[:, 1].std() > 0.06 and r[:, 2].std() > 0.05 and r[:, 5].std() > 0.5
    assert 0.2 < (r[:, 6] > 0).mean() < 0.8  # open and closed grippers
    # MuJoCo's own collision check: no finger touches anything.
    m = env.model
    fingers = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in ("finger_left", "finger_right")}
    d = mujoco.MjData(m)
    for i in np.flatnonzero(mask):
        env.cpu_data(st, i, d)
        mujoco.mj_forward(m, d)
        touching = [(c.geom1, c.geom2) for c in d.contact[:d.ncon] if {c.geom1, c.geom2} & fingers]
        assert not touching, (i, robot[i], [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in touching[0]])
    # The fingers match the gripper state.
    fq = np.asarray(st.data.qpos)[:, list(env.layout.finger_qpos)]
    np.testing.assert_allclose(fq[mask & (robot[:, 6] < 0)], 0.0)


def test_label_windows_cut_at_firings():
    seg = Segment(index=0, asked="open_drawer", start=10, stop=60, success=True,
                  fired={"move_slider_left": 20, "open_drawer": 59})
    quiet = Segment(index=1, asked="close_drawer", start=60, stop=90, success=False)
    tie = Segment(index=2, asked="turn_on_led", start=90, stop=100, success=True,
                  fired={"turn_on_lightbulb": 99, "turn_on_led": 99})
    ws = label_windows([seg, quiet, tie], length=100)
    assert [(w.task, w.asked, w.start, w.stop) for w in ws] == [
        ("move_slider_left", "open_drawer", 10, 21), ("open_drawer", "open_drawer", 21, 60),
        ("turn_on_led", "turn_on_led", 90, 100)]
    assert ws[2].fired == ("turn_on_led", "turn_on_lightbulb")
    tailed = label_windows([seg], length=62, tail=5)
    assert [(w.start, w.stop, w.fired_step) for w in tailed] == [(10, 26, 20), (21, 62, 59)]
    with pytest.raises(ValueError, match="tail"):
        label_windows([seg], 100, tail=-1)


@pytest.mark.slow
def test_experts_succeed_from_random_starts():
    env = get_env("A")
    expert = get_expert(env)
    rng = np.random.default_rng(3)
    codes = np.stack([symbolic.encode(symbolic.setup_for(t, rng)[0]) for t in ARTICULATED])
    n = len(ARTICULATED)
    st = env.reset(jax.random.split(jax.random.key(3), n), jnp.asarray(codes), random_start=True)
    _, ok, steps, _ = run_subtasks(env, expert, st, np.array([task_id(t) for t in ARTICULATED]), np.ones(n, bool),
                                   360, jax.random.key(4))
    assert ok.all(), [t for t, o in zip(ARTICULATED, ok) if not o]


class _DoesOther:
    """The scripted expert, except that asked `asked` it plans `does` (and it never retries a plan)."""

    def __init__(self, expert, asked: str, does: str):
        self.expert = expert
        self.map = np.arange(len(TASKS) + 1, dtype=np.int32)
        self.map[task_id(asked)] = task_id(does)

    def start(self, scene, ids, keys):
        return self.expert.start(scene, jnp.asarray(self.map[np.asarray(ids)]), keys)

    def replan(self, st, scene, ids, key, mask):
        return self.expert.replan(st, scene, self.map[np.asarray(ids)], key, mask)

    def act(self, st, scene, keys):
        return self.expert.act(st, scene, keys)

    def finished(self, st):
        return jnp.zeros(st.n.shape, bool)


@pytest.mark.slow
def test_chain_labels_what_happened_not_what_was_asked():
    """Asked to turn on the light bulb, the expert presses the button: the window is labelled turn_on_led;
    the next subtask starts where that one ended, and the LED it toggles is labelled turn_off_led."""
    env = get_env("A")
    expert = _DoesOther(get_expert(env), "turn_on_lightbulb", "turn_on_led")
    n = 2
    codes = jnp.asarray(np.stack([symbolic.encode(LIGHTS_OFF)] * n))
    st = env.reset(jax.random.split(jax.random.key(5), n), codes, random_start=True)
    rec = Recording(n)
    _, segs, _ = run_chains(env, expert, st, 2, ["turn_on_lightbulb", "turn_off_led"], np.random.default_rng(0),
                            jax.random.key(6), max_steps=100, recording=rec)
    for i in range(n):
        a = rec.arrays(i)
        first, second = segs[i]
        assert first.asked == "turn_on_lightbulb" and not first.success and first.stop - first.start == 100
        assert second.start == first.stop  # no reset, no unrecorded steps in between
        step = np.abs(np.diff(a["robot_obs"][:, :3], axis=0)).max()
        assert step < E.MAX_LEAD_POS, step  # the TCP moves continuously over the whole play
        ws = label_windows(segs[i], rec.length(i))
        assert [(w.task, w.segment) for w in ws] == [("turn_on_led", 0), ("turn_off_led", 1)]
        led = a["scene_obs"][:, 5]
        for w, before, after in ((ws[0], 0, 1), (ws[1], 1, 0)):
            # The detector fired at the window's last step: the LED flipped by that step's action.
            assert led[w.stop - 1] == before and (w.stop == len(led) or led[w.stop] == after)
            assert (led[w.start:w.stop] == before).all()
        assert ws[1].start == first.stop  # between the first firing and the timeout nothing fired: no label
