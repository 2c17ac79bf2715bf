"""Child process of `seer_jax.envs.render.MujocoRenderer`: renders with mujoco.Renderer (GL from MUJOCO_GL,
which the parent sets).

Started as `python -m seer_jax.envs.gl_worker` with SEER_JAX_GL_WORKER=1 (so `seer_jax.envs` keeps the GL
backend). Protocol over stdin/stdout, pickled: the parent sends (variant, size) once, then
(qpos (N, nq), mocap_pos (N, nmocap, 3)) per batch, and None to stop; each reply is
(rgb_static, rgb_gripper), each (N, size, size, 3) uint8, or an error string. The renderer is closed
before the process exits: left to interpreter shutdown, its GL context's finalizer fails.
"""

import pickle
import sys

import numpy as np


def _serve(inp, out, render) -> None:
    while True:
        try:
            msg = pickle.load(inp)
        except EOFError:  # the parent went away without saying stop
            return
        if msg is None:
            return
        try:
            reply = render(*msg)
        except Exception as e:  # report to the parent instead of dying silently
            reply = f"{type(e).__name__}: {e}"
        pickle.dump(reply, out, protocol=pickle.HIGHEST_PROTOCOL)
        out.flush()


def main() -> int:
    import mujoco

    from seer_jax.envs.scene import Layout, build_model

    inp, out = sys.stdin.buffer, sys.stdout.buffer
    variant, size = pickle.load(inp)
    m = build_model(variant)
    cams = [Layout.of(m).static_cam, Layout.of(m).gripper_cam]
    d = mujoco.MjData(m)
    try:
        r = mujoco.Renderer(m, size, size)
    except Exception as e:  # no GL context: every request gets the reason
        error = f"mujoco.Renderer could not start: {type(e).__name__}: {e}"
        _serve(inp, out, lambda *_: error)
        return 1

    def render(qpos, mocap):
        img = np.empty((2, qpos.shape[0], size, size, 3), np.uint8)
        for i in range(qpos.shape[0]):
            d.qpos[:] = qpos[i]
            d.mocap_pos[:] = mocap[i]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_camlight(m, d)
            for c, cam in enumerate(cams):
                r.update_scene(d, camera=cam)
                img[c, i] = r.render()
        return img[0], img[1]

    try:
        _serve(inp, out, render)
    finally:
        r.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
