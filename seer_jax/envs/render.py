"""Rendering the two playtable cameras for N worlds, behind one interface with two backends.

- `WarpRenderer`: MJX-Warp's batch ray-tracer (`mjx.render`, `impl="warp"`) for all worlds in one jit'd
  call, on the GPU or the CPU; needs only `warp-lang` (a PyPI wheel, in the `sim` extra). The physics state
  (which MJX steps with `impl="jax"`) is copied into Warp data by position (qpos, mocap) and Warp recomputes
  kinematics before rendering.
- `MujocoRenderer`: `mujoco.Renderer` (OpenGL through the system's EGL or OSMesa library), one world and
  camera at a time, in a child process (`seer_jax.envs.gl_worker`: OSMesa and TensorFlow cannot share a
  process; see `seer_jax.envs.__init__`). The child gets MUJOCO_GL from `gl_backend()`.

`make_renderer(env, size, num_worlds, backend="auto")`: "auto" takes Warp wherever warp-lang imports, else
OpenGL through EGL, else through OSMesa, whichever library loads; `renderer.name` says which one runs
("warp", "mujoco-egl", "mujoco-osmesa"). Both return `(rgb_static, rgb_gripper)`, each (N, size, size, 3)
uint8.
"""

from __future__ import annotations

import atexit
import ctypes
import ctypes.util
import functools
import os
import pickle
import subprocess
import sys
import tempfile
from typing import Protocol

import jax
import jax.numpy as jnp
import numpy as np

from seer_jax.envs.env import EnvState, PlayTableEnv

CAMERAS = ("static_cam", "gripper_cam")
BACKENDS = ("auto", "warp", "mujoco")
GL_LIBRARIES = {"egl": "EGL", "osmesa": "OSMesa"}  # MUJOCO_GL -> the library it loads, in order of preference
WARP_FIX = "pip install warp-lang==1.18.0"
GL_FIX = "install an EGL or OSMesa library (e.g. apt-get install libegl1 or libosmesa6)"


class RendererUnavailable(RuntimeError):
    """No renderer of the kind asked for can run on this machine; the message names the fix."""


class Renderer(Protocol):
    name: str
    size: int

    def render(self, state: EnvState) -> tuple[np.ndarray, np.ndarray]: ...

    def render_arrays(self, qpos, mocap_pos) -> tuple[np.ndarray, np.ndarray]: ...


@functools.cache
def warp_available() -> bool:
    """Whether warp-lang imports (it renders on the GPU and on the CPU)."""
    try:
        import warp  # noqa: F401
    except (ImportError, RuntimeError, OSError):
        return False
    return True


@functools.cache
def gl_library(name: str) -> bool:
    """Whether the system library lib<name> ("EGL", "OSMesa") loads, looked up as PyOpenGL looks it up."""
    path = ctypes.util.find_library(name)
    if path is None:
        return False
    try:
        ctypes.CDLL(path)
    except OSError:
        return False
    return True


def gl_backend() -> str | None:
    """The MUJOCO_GL for `mujoco.Renderer`: MUJOCO_GL itself when the user set it (egl, osmesa or glfw), else
    egl or osmesa, whichever system library loads; None when neither does."""
    chosen = os.environ.get("MUJOCO_GL", "").lower()
    if chosen in ("egl", "osmesa", "glfw"):
        lib = GL_LIBRARIES.get(chosen)
        if lib and not gl_library(lib):
            raise RendererUnavailable(f"MUJOCO_GL={chosen} but lib{lib} does not load; unset MUJOCO_GL to choose "
                                      f"automatically, or {GL_FIX}")
        return chosen
    return next((gl for gl, lib in GL_LIBRARIES.items() if gl_library(lib)), None)


def select_backend(backend: str = "auto") -> str:
    """The renderer `make_renderer(..., backend)` builds here: "warp" or "mujoco-<MUJOCO_GL>". Raises
    RendererUnavailable, naming the fix, when none can run."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown render backend {backend!r}; expected one of {', '.join(BACKENDS)}")
    if backend != "mujoco" and warp_available():
        return "warp"
    if backend == "warp":
        raise RendererUnavailable(f"the warp renderer needs warp-lang: {WARP_FIX}")
    gl = gl_backend()
    if gl is None:
        if backend == "auto":
            raise RendererUnavailable(f"no renderer can run here: {WARP_FIX} (CPU or GPU, no system library), "
                                      f"or {GL_FIX}")
        raise RendererUnavailable(f"mujoco.Renderer finds no OpenGL library: {GL_FIX}, or use the warp "
                                  f"renderer ({WARP_FIX})")
    return f"mujoco-{gl}"


class _GLWorker:
    """A `python -m seer_jax.envs.gl_worker` child rendering one (variant, size) with MUJOCO_GL=`gl`."""

    def __init__(self, variant, size: int, gl: str):
        from seer_jax.envs import GL_WORKER_FLAG

        root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)
        env = dict(os.environ, **{GL_WORKER_FLAG: "1", "PYTHONPATH": path, "MUJOCO_GL": gl})
        if gl in GL_LIBRARIES:
            env["PYOPENGL_PLATFORM"] = gl
        self.gl = gl
        self.proc = subprocess.Popen([sys.executable, "-m", "seer_jax.envs.gl_worker"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, env=env)
        self._send((variant, size))

    def _send(self, obj):
        pickle.dump(obj, self.proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
        self.proc.stdin.flush()

    def render(self, qpos: np.ndarray, mocap: np.ndarray):
        if self.proc.poll() is not None:
            raise RuntimeError(f"the mujoco render worker exited with code {self.proc.returncode}")
        self._send((qpos, mocap))
        try:
            reply = pickle.load(self.proc.stdout)
        except EOFError:
            raise RuntimeError(f"the mujoco render worker (MUJOCO_GL={self.gl}) died") from None
        if isinstance(reply, str):
            raise RuntimeError(f"the mujoco render worker failed: {reply}")
        return reply

    def close(self):
        if self.proc.poll() is None:
            self._send(None)
            self.proc.wait(timeout=10)


# One worker per (variant, size, MUJOCO_GL), kept for the life of the process (starting one costs seconds).
_WORKERS: dict = {}


def _worker(variant, size: int, gl: str) -> _GLWorker:
    key = (variant, size, gl)
    w = _WORKERS.get(key)
    if w is None or w.proc.poll() is not None:
        if not _WORKERS:
            atexit.register(lambda: [x.close() for x in _WORKERS.values()])
        w = _WORKERS[key] = _GLWorker(variant, size, gl)
    return w


def close_workers() -> None:
    """End every render worker (the next `MujocoRenderer` starts its own), e.g. between the variants of a
    long build."""
    while _WORKERS:
        _WORKERS.popitem()[1].close()


class MujocoRenderer:
    """OpenGL rendering through `mujoco.Renderer` in a child process, world by world. `gl` is the child's
    MUJOCO_GL (default: `gl_backend()`)."""

    def __init__(self, env: PlayTableEnv, size: int, gl: str | None = None):
        gl = gl or select_backend("mujoco").removeprefix("mujoco-")
        self.name = f"mujoco-{gl}"
        self.env, self.size = env, int(size)
        m = env.model
        if self.size > min(m.vis.global_.offwidth, m.vis.global_.offheight):
            raise ValueError(f"image size {size} exceeds the offscreen buffer "
                             f"{m.vis.global_.offwidth}x{m.vis.global_.offheight}")
        self._worker = _worker(env.variant, self.size, gl)

    def render(self, state: EnvState) -> tuple[np.ndarray, np.ndarray]:
        return self.render_arrays(state.data.qpos, state.data.mocap_pos)

    def render_arrays(self, qpos, mocap_pos) -> tuple[np.ndarray, np.ndarray]:
        """Both cameras of N worlds given their positions: qpos (N, nq), mocap_pos (N, nmocap, 3)."""
        return self._worker.render(np.asarray(qpos, np.float64), np.asarray(mocap_pos, np.float64))


def pose_model(m):
    """A copy of `m` whose forward pass stops at poses (kinematics, cameras, lights): the renderer needs no
    contacts or constraint forces, and computing them only cost time and solver warnings."""
    import copy

    import mujoco

    pm = copy.deepcopy(m)
    pm.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT) | int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    return pm


class WarpRenderer:
    """Batch ray-traced rendering of `num_worlds` worlds with MJX-Warp (`mjx.render`)."""

    name = "warp"

    def __init__(self, env: PlayTableEnv, size: int, num_worlds: int):
        select_backend("warp")
        from mujoco import mjx

        _init_warp()
        self.env, self.size, self.num_worlds = env, int(size), int(num_worlds)
        m = pose_model(env.model)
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
        static, grip = self.render_device(qpos, mocap_pos)
        return np.asarray(static), np.asarray(grip)

    def render_device(self, qpos, mocap_pos) -> tuple[jax.Array, jax.Array]:
        """The two views as device arrays, without the copy to the host."""
        n = qpos.shape[0]
        if n != self.num_worlds:
            raise ValueError(f"this warp renderer was built for {self.num_worlds} worlds, got {n}")
        return tuple(self._fn(jnp.asarray(qpos), jnp.asarray(mocap_pos)))


def _init_warp() -> None:
    """Initialise Warp without its banner and per-kernel load lines, and without the native line saying a
    CPU-only machine has no CUDA driver (JAX's device list already says so)."""
    import warp

    warp.config.log_level = warp.LOG_WARNING
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            warp.init()
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            lines = tmp.read().decode(errors="replace").splitlines(keepends=True)
            sys.stderr.write("".join(x for x in lines if "Could not find or load the NVIDIA CUDA driver" not in x))


def make_renderer(env: PlayTableEnv, size: int, num_worlds: int, backend: str = "auto") -> Renderer:
    """`backend`: "warp", "mujoco" (OpenGL, MUJOCO_GL chosen by `gl_backend`) or "auto" (`select_backend`)."""
    if size < 16 or size > 640:
        raise ValueError(f"image size must be in [16, 640], got {size}")
    chosen = select_backend(backend)
    if chosen == "warp":
        return WarpRenderer(env, size, num_worlds)
    return MujocoRenderer(env, size, chosen.removeprefix("mujoco-"))
