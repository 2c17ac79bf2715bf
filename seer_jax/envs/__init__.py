"""The MJX playtable: a CALVIN-style language-conditioned tabletop suite (see docs/playtable.md).

MuJoCo (where installed: the sim extra) is imported here with its GL backend disabled: with
MUJOCO_GL=osmesa, `import mujoco` loads PyOpenGL's OSMesa platform, which TensorFlow (the RLDS writer,
the data pipelines) cannot share a process with. `mujoco.Renderer` runs in a child process instead
(`seer_jax.envs.render`), which gets MUJOCO_GL from `render.gl_backend()`. Without MuJoCo the modules
that need no simulator (`playtable_schema`, `synthetic`) still import.

`mujoco.mjx` probes for warp-lang on import and prints "Failed to import warp: ..." when it is missing;
that probe runs quietly here (whether Warp renders is `render.select_backend`'s question).
"""

import contextlib as _contextlib
import importlib.machinery as _machinery
import importlib.util as _util
import io as _io
import os as _os
import sys as _sys

GL_WORKER_FLAG = "SEER_JAX_GL_WORKER"
_WARP_PROBE = "mujoco.mjx.warp"

if "mujoco" not in _sys.modules and not _os.environ.get(GL_WORKER_FLAG) and _util.find_spec("mujoco") is not None:
    _gl = _os.environ.get("MUJOCO_GL")
    _os.environ["MUJOCO_GL"] = "disable"
    try:
        import mujoco  # noqa: F401
    finally:
        if _gl is None:
            del _os.environ["MUJOCO_GL"]
        else:
            _os.environ["MUJOCO_GL"] = _gl


class _QuietWarpProbe:
    """A one-shot import finder: loads `mujoco.mjx.warp` with its stdout captured, and passes on every line
    except the "No module named 'warp'" reports."""

    @classmethod
    def find_spec(cls, name, path=None, target=None):
        if name != _WARP_PROBE:
            return None
        _sys.meta_path.remove(cls)
        spec = _machinery.PathFinder.find_spec(name, path)
        if spec is None or spec.loader is None:
            return spec
        run = spec.loader.exec_module

        def exec_module(module):
            buf = _io.StringIO()
            try:
                with _contextlib.redirect_stdout(buf):
                    run(module)
            finally:
                lines = buf.getvalue().splitlines(keepends=True)
                _sys.stdout.write("".join(x for x in lines if "No module named 'warp'" not in x))

        spec.loader.exec_module = exec_module
        return spec


if _WARP_PROBE not in _sys.modules and _QuietWarpProbe not in _sys.meta_path:
    _sys.meta_path.insert(0, _QuietWarpProbe)
