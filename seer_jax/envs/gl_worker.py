"""Child process of `seer_jax.envs.render.MujocoRenderer`: renders with mujoco.Renderer (GL from MUJOCO_GL).

Started as `python -m seer_jax.envs.gl_worker` with SEER_JAX_GL_WORKER=1 (so `seer_jax.envs` keeps the GL
backend). Protocol over stdin/stdout, pickled: the parent sends (variant, size) once, then
(qpos (N, nq), mocap_pos (N, nmocap, 3)) per batch, and None to stop; each reply is
(rgb_static, rgb_gripper), each (N, size, size, 3) uint8, or an error string.
"""

import pickle
import sys

import numpy as np


def main() -> int:
    import mujoco

    from seer_jax.envs.scene import Layout, build_model

    inp, out = sys.stdin.buffer, sys.stdout.buffer
    variant, size = pickle.load(inp)
    m = build_model(variant)
    cams = [Layout.of(m).static_cam, Layout.of(m).gripper_cam]
    r = mujoco.Renderer(m, size, size)
    d = mujoco.MjData(m)
    while True:
        msg = pickle.load(inp)
        if msg is None:
            return 0
        try:
            qpos, mocap = msg
            img = np.empty((2, qpos.shape[0], size, size, 3), np.uint8)
            for i in range(qpos.shape[0]):
                d.qpos[:] = qpos[i]
                d.mocap_pos[:] = mocap[i]
                mujoco.mj_kinematics(m, d)
                mujoco.mj_camlight(m, d)
                for c, cam in enumerate(cams):
                    r.update_scene(d, camera=cam)
                    img[c, i] = r.render()
            reply = (img[0], img[1])
        except Exception as e:  # report to the parent instead of dying silently
            reply = f"{type(e).__name__}: {e}"
        pickle.dump(reply, out, protocol=pickle.HIGHEST_PROTOCOL)
        out.flush()


if __name__ == "__main__":
    sys.exit(main())
