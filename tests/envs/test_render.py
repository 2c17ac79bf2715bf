"""Rendered cameras show the scene: images vary, a block's colour is in the static view where the block
is, and the LED's glow appears when it is on. Both backends meet the same expectations and render the same
world alike: Warp (warp-lang, no system library) wherever it imports, mujoco.Renderer where an EGL or
OSMesa library loads. The automatic choice is checked with the library probe patched, whatever this
machine has."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from seer_jax.envs import render, symbolic
from seer_jax.envs.env import get_env
from seer_jax.envs.render import GL_LIBRARIES, RendererUnavailable, make_renderer, select_backend, warp_available

HAS_GL = any(render.gl_library(lib) for lib in GL_LIBRARIES.values())
needs_gl = pytest.mark.skipif(not HAS_GL, reason="no EGL or OSMesa library loads on this machine")
needs_warp = pytest.mark.skipif(not warp_available(), reason="warp-lang not installed")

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


@needs_gl
def test_mujoco_renderer_shows_the_scene():
    _check("mujoco")


@needs_warp
def test_warp_renderer_shows_the_scene():
    _check("warp")


@needs_warp
@needs_gl
def test_warp_and_opengl_render_the_same_world_alike():
    """Warp ray-traces, OpenGL rasterises: they differ along edges (sub-pixel coverage), not in what is where."""
    env, st = _state(led=1)
    warp_views = make_renderer(env, SIZE, 2, "warp").render(st)
    gl_views = make_renderer(env, SIZE, 2, "mujoco").render(st)
    for view, a, b in zip(("static", "gripper"), warp_views, gl_views):
        d = np.abs(a.astype(int) - b.astype(int))
        assert d.mean() < 12, (view, d.mean())
        assert (d.max(-1) > 32).mean() < 0.2, (view, (d.max(-1) > 32).mean())
        means = np.abs(a.reshape(-1, 3).mean(0) - b.reshape(-1, 3).mean(0))
        assert means.max() < 4, (view, means)


def _machine(monkeypatch, warp: bool, libs: set):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(render, "warp_available", lambda: warp)
    monkeypatch.setattr(render, "gl_library", lambda name: name in libs)


def test_renderer_selection_without_mujoco_gl(monkeypatch):
    _machine(monkeypatch, warp=True, libs={"EGL", "OSMesa"})
    assert select_backend() == "warp" and select_backend("mujoco") == "mujoco-egl"
    _machine(monkeypatch, warp=False, libs={"EGL", "OSMesa"})
    assert select_backend() == "mujoco-egl"
    _machine(monkeypatch, warp=False, libs={"OSMesa"})
    assert select_backend() == "mujoco-osmesa"
    monkeypatch.setenv("MUJOCO_GL", "egl")
    with pytest.raises(RendererUnavailable, match="MUJOCO_GL=egl but libEGL does not load"):
        select_backend()
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    assert select_backend("mujoco") == "mujoco-osmesa"


def test_no_renderer_is_one_line_naming_the_fix(monkeypatch):
    _machine(monkeypatch, warp=False, libs=set())
    env = get_env("A")
    for backend, fix in (("auto", "pip install warp-lang"), ("warp", "pip install warp-lang"),
                         ("mujoco", "EGL or OSMesa")):
        with pytest.raises(RendererUnavailable, match=fix) as e:
            make_renderer(env, 32, 1, backend)
        assert "\n" not in str(e.value)


@needs_warp
@pytest.mark.slow
def test_warp_renders_poses_alone_as_the_full_forward_pass(monkeypatch):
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
