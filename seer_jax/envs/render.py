"""Rendering the two playtable cameras for N worlds, behind one interface with two backends.

- `WarpRenderer`: MJX-Warp's batch ray-tracer (`mjx.render`, `impl="warp"`) for all worlds in one jit'd
  call; needs `warp-lang`. The physics state (which MJX steps with `impl="jax"`) is copied into Warp
  data by position (qpos, mocap) and Warp recomputes kinematics before rendering.
- `MujocoRenderer`: `mujoco.Renderer` (OpenGL: EGL on a GPU machine, OSMesa on a CPU), one world and
  camera at a time.

`make_renderer(env, size, num_worlds, backend="auto")` picks Warp when it is importable.
Both return `(rgb_static, rgb_gripper)`, each (N, size, size, 3) uint8.
"""

from __future__ import annotations

import importlib.util
import os
from typing import Protocol

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from seer_jax.envs.env import EnvState, PlayTableEnv

CAMERAS = ("static_cam", "gripper_cam")


class Renderer(Protocol):
    name: str
    size: int

    def render(self, state: EnvState) -> tuple[np.ndarray, np.ndarray]: ...

    def render_arrays(self, qpos, mocap_pos) -> tuple[np.ndarray, np.ndarray]: ...


def warp_available() -> bool:
    return importlib.util.find_spec("warp") is not None


# One GL renderer per (model, size) for the life of the process. Freeing a mujoco.Renderer frees its
# MjrContext in whatever GL context is current, which breaks another live renderer (seen with OSMesa:
# the second renderer of a process then returns garbage); kept renderers are never freed.
_GL_RENDERERS: dict[tuple[int, int], tuple[mujoco.MjModel, mujoco.Renderer]] = {}


def _gl_renderer(m: mujoco.MjModel, size: int) -> mujoco.Renderer:
    key = (id(m), size)
    if key not in _GL_RENDERERS:
        _GL_RENDERERS[key] = (m, mujoco.Renderer(m, size, size))
    return _GL_RENDERERS[key][1]


class MujocoRenderer:
    """OpenGL rendering through `mujoco.Renderer`, world by world."""

    name = "mujoco"

    def __init__(self, env: PlayTableEnv, size: int):
        if "MUJOCO_GL" not in os.environ:
            raise RuntimeError("mujoco.Renderer needs MUJOCO_GL set before mujoco is imported "
                               "(egl on a GPU machine, osmesa on a CPU: apt-get install libosmesa6)")
        self.env, self.size = env, int(size)
        m = env.model
        if self.size > min(m.vis.global_.offwidth, m.vis.global_.offheight):
            raise ValueError(f"image size {size} exceeds the offscreen buffer "
                             f"{m.vis.global_.offwidth}x{m.vis.global_.offheight}")
        self._r = _gl_renderer(m, self.size)
        self._d = mujoco.MjData(m)
        self._cams = [env.layout.static_cam, env.layout.gripper_cam]

    def render(self, state: EnvState) -> tuple[np.ndarray, np.ndarray]:
        return self.render_arrays(state.data.qpos, state.data.mocap_pos)

    def render_arrays(self, qpos, mocap_pos) -> tuple[np.ndarray, np.ndarray]:
        """Both cameras of N worlds given their positions: qpos (N, nq), mocap_pos (N, nmocap, 3)."""
        qpos, mocap = np.asarray(qpos), np.asarray(mocap_pos)
        n = qpos.shape[0]
        out = np.empty((2, n, self.size, self.size, 3), np.uint8)
        m, d = self.env.model, self._d
        for i in range(n):
            d.qpos[:] = qpos[i]
            d.mocap_pos[:] = mocap[i]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_camlight(m, d)
            for c, cam in enumerate(self._cams):
                self._r.update_scene(d, camera=cam)
                out[c, i] = self._r.render()
        return out[0], out[1]


class WarpRenderer:
    """Batch ray-traced rendering of `num_worlds` worlds with MJX-Warp (`mjx.render`)."""

    name = "warp"

    def __init__(self, env: PlayTableEnv, size: int, num_worlds: int):
        if not warp_available():
            raise RuntimeError("the warp renderer needs warp-lang (pip install warp-lang==1.18.0)")
        from mujoco import mjx

        self.env, self.size, self.num_worlds = env, int(size), int(num_worlds)
        m = env.model
        self._mx = mjx.put_model(m, impl="warp")
        d0 = mjx.make_data(m, impl="warp", naconmax=64 * self.num_worlds, njmax=256)
        ncam = m.ncam
        rc = mjx.create_render_context(
            mjm=m, nworld=self.num_worlds, cam_res=(self.size, self.size), render_rgb=(True,) * ncam,
            render_depth=(False,) * ncam, use_textures=False, use_shadows=False, enabled_geom_groups=[0, 1, 2])
        self._rc = rc
        rcp = rc.pytree()
        cams = [env.layout.static_cam, env.layout.gripper_cam]
        mx = self._mx

        def one(qpos, mocap_pos):
            d = d0.replace(qpos=qpos, mocap_pos=mocap_pos)
            d = mjx.forward(mx, d)
            d = mjx.refit_bvh(mx, d, rcp)
            rgb, _, _ = mjx.render(mx, d, rcp)
            return [(mjx.get_rgb(rcp, c, rgb) * 255.0 + 0.5).astype(jnp.uint8) for c in cams]

        self._fn = jax.jit(jax.vmap(one))

    def render(self, state: EnvState) -> tuple[np.ndarray, np.ndarray]:
        return self.render_arrays(state.data.qpos, state.data.mocap_pos)

    def render_arrays(self, qpos, mocap_pos) -> tuple[np.ndarray, np.ndarray]:
        n = qpos.shape[0]
        if n != self.num_worlds:
            raise ValueError(f"this warp renderer was built for {self.num_worlds} worlds, got {n}")
        static, grip = self._fn(jnp.asarray(qpos), jnp.asarray(mocap_pos))
        return np.asarray(static), np.asarray(grip)


def make_renderer(env: PlayTableEnv, size: int, num_worlds: int, backend: str = "auto") -> Renderer:
    """`backend`: "warp", "mujoco", or "auto" (warp when warp-lang is importable, else mujoco)."""
    if size < 16 or size > 640:
        raise ValueError(f"image size must be in [16, 640], got {size}")
    if backend == "auto":
        backend = "warp" if warp_available() else "mujoco"
    if backend == "warp":
        return WarpRenderer(env, size, num_worlds)
    if backend == "mujoco":
        return MujocoRenderer(env, size)
    raise ValueError(f"unknown render backend {backend!r}; expected auto, warp or mujoco")
