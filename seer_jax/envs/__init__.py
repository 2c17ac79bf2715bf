"""The MJX playtable: a CALVIN-style language-conditioned tabletop suite (see docs/playtable.md).

MuJoCo is imported here with its GL backend disabled: with MUJOCO_GL=osmesa, `import mujoco` loads
PyOpenGL's OSMesa platform, and TensorFlow (the RLDS writer, the data pipelines) then crashes the
process (seen with tensorflow-cpu 2.21). `mujoco.Renderer` runs in a child process instead
(`seer_jax.envs.render`), which imports mujoco with the GL backend named by MUJOCO_GL.
"""

import os as _os
import sys as _sys

GL_WORKER_FLAG = "SEER_JAX_GL_WORKER"

if "mujoco" not in _sys.modules and not _os.environ.get(GL_WORKER_FLAG):
    _gl = _os.environ.get("MUJOCO_GL")
    _os.environ["MUJOCO_GL"] = "disable"
    try:
        import mujoco  # noqa: F401
    finally:
        if _gl is None:
            del _os.environ["MUJOCO_GL"]
        else:
            _os.environ["MUJOCO_GL"] = _gl
