"""Rendered cameras show the scene: images vary, a block's colour is in the static view where the block
is, and the LED's glow appears when it is on. The mujoco.Renderer (OSMesa) backend runs on the CPU; the
Warp batch renderer is checked against the same expectations when warp-lang is installed."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from seer_jax.envs import symbolic
from seer_jax.envs.env import get_env
from seer_jax.envs.render import make_renderer, warp_available

SIZE = 64
RED = np.array([0.85, 0.08, 0.08]) * 255


def _state(led: int):
    env = get_env("A")
    s = {"red": "table", "blue": "table", "pink": "table", "drawer": "closed", "slider": "left",
         "lightbulb": 0, "led": led}
    codes = jnp.asarray(np.stack([symbolic.encode(s)] * 2))
    return env, env.reset(jax.random.split(jax.random.key(4), 2), codes)


def _reddish(img):
    d = np.abs(img.astype(float) - RED).sum(-1)
    return (d < 120) & (img[..., 0] > 120)


def _hide_red(env, state):
    a = env.layout.block_qpos[0]
    return state.replace(data=state.data.replace(qpos=state.data.qpos.at[:, a:a + 3].set(jnp.array([0.0, 3.0, -1.0]))))


def _check(backend):
    env, st = _state(led=0)
    r = make_renderer(env, SIZE, 2, backend)
    static, grip = r.render(st)
    assert static.shape == (2, SIZE, SIZE, 3) and static.dtype == np.uint8 and grip.shape == static.shape
    assert static.std() > 10 and grip.std() > 5, "an image is (nearly) constant"
    red = _reddish(static[0]).sum()
    gone = _reddish(r.render(_hide_red(env, st))[0][0]).sum()
    assert red >= 6 and gone < red / 3, (red, gone)
    _, lit = _state(led=1)
    diff = np.abs(r.render(lit)[0][0].astype(int) - static[0].astype(int)).sum(-1)
    assert (diff > 60).sum() >= 2, "the LED glow is not visible in the static view"
    return static


def test_mujoco_renderer_shows_the_scene():
    _check("mujoco")


@pytest.mark.skipif(not warp_available(), reason="warp-lang not installed")
@pytest.mark.slow
def test_warp_renderer_shows_the_scene():
    _check("warp")


@pytest.mark.skipif(not warp_available(), reason="warp-lang not installed")
@pytest.mark.slow
def test_warp_renders_poses_alone_as_the_full_forward_pass(monkeypatch):
    from seer_jax.envs import render

    env, st = _state(led=1)
    st = env.step(st, jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (2, 7)), jnp.float32))
    poses = render.WarpRenderer(env, SIZE, 2).render(st)
    assert env.model.opt.disableflags == 0, "the renderer changed the physics model"
    monkeypatch.setattr(render, "pose_model", lambda m: m)  # contacts and constraints solved too
    full = render.WarpRenderer(env, SIZE, 2).render(st)
    for a, b in zip(poses, full):
        np.testing.assert_array_equal(a, b)


def test_bad_renderer_arguments():
    env = get_env("A")
    with pytest.raises(ValueError, match="image size"):
        make_renderer(env, 8, 1, "mujoco")
    with pytest.raises(ValueError, match="unknown render backend"):
        make_renderer(env, 32, 1, "vulkan")
