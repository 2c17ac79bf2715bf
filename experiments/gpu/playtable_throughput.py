"""Playtable throughput on one accelerator: physics steps/s and rendered frames/s, JSON out.

Measures, for 256 and 1024 worlds: MJX physics (`PlayTableEnv.step`, one control step = SUBSTEPS physics
steps), and rendering of both cameras at 128 and 224 px with every backend that works here (MJX-Warp
`mjx.render` when warp-lang imports; `mujoco.Renderer` with MUJOCO_GL, default egl). Frames/s counts
both cameras and includes the copy of the images to the host; for Warp, `device_frames_per_s` times the
same renders left on the device. A time budget (default 200 s) skips what would not fit; skipped and
failed parts are recorded with their reason, never silently dropped.

    PYTHONPATH=/tmp/site python experiments/gpu/playtable_throughput.py [--out PATH] [--budget-s 200]

Writes PATH (default $OUT/playtable_throughput.json, else experiments/results/playtable_throughput.json).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("XLA_PYTHON_CLIENT_MEM_FRACTION", "0.45")  # leave room for Warp's own buffers

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402


def _codes(n: int, seed: int) -> np.ndarray:
    from seer_jax.envs import symbolic

    rng = np.random.default_rng(seed)
    return np.stack([symbolic.encode(symbolic.random_initial(rng)) for _ in range(n)])


def physics(env, n: int, steps: int) -> dict:
    state = env.reset(jax.random.split(jax.random.key(0), n), jnp.asarray(_codes(n, 0)))
    actions = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (n, 7)).astype(np.float32))
    t = time.perf_counter()
    state = env.step(state, actions)
    jax.block_until_ready(state)
    compile_s = time.perf_counter() - t
    t = time.perf_counter()
    for _ in range(steps):
        state = env.step(state, actions)
    jax.block_until_ready(state)
    dt = time.perf_counter() - t
    from seer_jax.envs.scene import SUBSTEPS

    return {"worlds": n, "control_steps": steps, "compile_s": compile_s,
            "control_steps_per_s": n * steps / dt, "physics_steps_per_s": n * steps * SUBSTEPS / dt}, state


def render(env, state, backend: str, size: int, n: int, calls: int) -> dict:
    from seer_jax.envs.render import make_renderer

    t = time.perf_counter()
    r = make_renderer(env, size, n, backend)
    s, g = r.render(state)
    build_s = time.perf_counter() - t
    t = time.perf_counter()
    for _ in range(calls):
        s, g = r.render(state)
    dt = time.perf_counter() - t
    frames = 2 * s.shape[0] * calls
    out = {"backend": backend, "worlds": n, "size": size, "calls": calls, "build_and_first_s": build_s,
           "frames_per_s": frames / dt, "mean_pixel": float(s.mean()), "pixel_std": float(s.std())}
    if hasattr(r, "render_device"):  # the same renders, left on the device: what the host copy costs
        qpos, mocap = jnp.asarray(state.data.qpos), jnp.asarray(state.data.mocap_pos)
        t = time.perf_counter()
        for _ in range(calls):
            views = r.render_device(qpos, mocap)
        jax.block_until_ready(views)
        out["device_frames_per_s"] = frames / (time.perf_counter() - t)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="JSON path")
    ap.add_argument("--budget-s", type=float, default=200.0)
    ap.add_argument("--variant", default="D")
    ap.add_argument("--worlds", default="256,1024")
    ap.add_argument("--sizes", default="128,224")
    ap.add_argument("--backends", default="warp,mujoco", help="render backends to try, of warp,mujoco")
    args = ap.parse_args()
    t0 = time.perf_counter()
    out = Path(args.out) if args.out else Path(os.environ["OUT"]) / "playtable_throughput.json" \
        if os.environ.get("OUT") else Path(__file__).resolve().parents[1] / "results" / "playtable_throughput.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    import mujoco

    from seer_jax.provenance import source_commit
    from seer_jax.envs.env import PlayTableEnv
    from seer_jax.envs.render import warp_available
    from seer_jax.envs.scene import SUBSTEPS, TIMESTEP

    res: dict = {
        "device": str(jax.devices()[0].device_kind), "platform": jax.devices()[0].platform,
        "jax": jax.__version__, "mujoco": mujoco.__version__, "python": platform.python_version(),
        "warp_available": warp_available(), "mujoco_gl": os.environ.get("MUJOCO_GL"), "git_commit": source_commit()[0],
        "config": {"variant": args.variant, "timestep": TIMESTEP, "substeps": SUBSTEPS, "cameras": 2,
                   "budget_s": args.budget_s},
        "physics": [], "render": [], "skipped": [], "errors": [],
    }
    if warp_available():
        import warp

        res["warp"] = warp.__version__

    def left() -> float:
        return args.budget_s - (time.perf_counter() - t0)

    def save():
        res["wall_s"] = time.perf_counter() - t0
        out.write_text(json.dumps(res, indent=2))

    env = PlayTableEnv(args.variant)
    worlds = [int(w) for w in args.worlds.split(",")]
    sizes = [int(s) for s in args.sizes.split(",")]
    asked = args.backends.split(",")
    backends = [b for b in asked if b != "warp" or warp_available()]
    if len(backends) < len(asked):
        res["skipped"].append({"what": "warp", "why": "warp-lang does not import"})
    for n in worlds:
        if left() < 20:
            res["skipped"].append({"what": f"physics+render {n} worlds", "why": "time budget"})
            continue
        try:
            p, state = physics(env, n, steps=20)
            res["physics"].append(p)
            print(json.dumps(p), flush=True)
        except Exception as e:  # record and go on: one failure must not lose the other numbers
            res["errors"].append({"what": f"physics {n}", "error": repr(e), "trace": traceback.format_exc()[-2000:]})
            save()
            continue
        save()
        for backend in backends:
            for size in sizes:
                if left() < 15:
                    res["skipped"].append({"what": f"{backend} {size}px {n} worlds", "why": "time budget"})
                    continue
                # mujoco.Renderer draws one frame at a time: a few dozen worlds give its rate.
                m = n if backend == "warp" else min(n, 32)
                sub = jax.tree_util.tree_map(lambda x: x[:m], state)
                try:
                    r = render(env, sub, backend, size, m, calls=5 if backend == "warp" else 2)
                    if backend == "mujoco":
                        r["note"] = f"serial renderer: rate measured on {m} worlds, independent of the batch"
                    res["render"].append(r)
                    print(json.dumps(r), flush=True)
                except Exception as e:
                    res["errors"].append({"what": f"{backend} {size}px {m} worlds", "error": repr(e),
                                          "trace": traceback.format_exc()[-2000:]})
                    if backend == "mujoco":
                        backends = [b for b in backends if b != "mujoco"]
                save()
    save()
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
