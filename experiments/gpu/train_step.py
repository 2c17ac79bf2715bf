"""Train-step speed and memory of a Seer preset on one accelerator: step time, samples/s, peak memory.

    python experiments/gpu/train_step.py OUT.json [--preset seer] [--batches 16 64] [--precisions bf16]
                                                  [--steps 20] [--warmup 3] [--attention xla|cudnn]
                                                  [--set section.field=value ...]

Each (batch, precision) runs in its own subprocess, so its peak memory is its own and an out-of-memory
run is recorded as such without losing the others. A run builds random parameters for the preset
(frozen MAE ViT-B/16 and CLIP text included, 224 px inputs for `seer`), a synthetic batch with the
pipeline schema (uint8 frames, fixed token ids: the text content does not change the cost), compiles the
jit'd train step of `seer_jax.train.step` (the same code `seer-jax train` runs, one micro-batch, AdamW,
donated state), runs `--warmup` untimed steps, then times `--steps` steps one by one (each waited for).
JSON: device, versions, git commit, and per run the config, compile time, step-time median/mean/min,
samples/s from the median, peak device memory (`memory_stats()["peak_bytes_in_use"]`), and the XLA
cost-analysis FLOPs of one step where the backend reports them. Run from anywhere (the repository root
goes on sys.path); the budget is a few minutes for the default two runs on an H100.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)


def git_commit() -> dict:
    def git(*args):
        try:
            return subprocess.run(["git", "-C", ROOT, *args], capture_output=True, text=True, timeout=10,
                                  check=True).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return None
    commit = git("rev-parse", "HEAD")
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit or os.environ.get("SEER_JAX_COMMIT"), "dirty": bool(status) if status is not None else None}


def versions() -> dict:
    import flax
    import jax
    import jaxlib
    import numpy
    import optax

    return {"python": platform.python_version(), "jax": jax.__version__, "jaxlib": jaxlib.__version__,
            "flax": flax.__version__, "optax": optax.__version__, "numpy": numpy.__version__}


def one_run(preset: str, batch: int, precision: str, steps: int, warmup: int, attention: str,
            overrides: list[str]) -> dict:
    """Measure in this process; returns the record."""
    import jax
    import numpy as np

    from seer_jax import parallel
    from seer_jax.config import get_preset, override, to_dict
    from seer_jax.train.data import GlobalBatches
    from seer_jax.train.optimizer import make_optimizer
    from seer_jax.train.state import abstract_state, init_state, state_shardings
    from seer_jax.train.step import make_train_step
    from seer_jax.train.synthetic import SyntheticSource

    cfg = override(get_preset(preset), [f"train.batch_size={batch}", "train.grad_accum=1",
                                        f"train.precision={precision}", f"model.attention_impl={attention}",
                                        "train.warmup_steps=10", "train.total_steps=1000",
                                        "train.mesh_data=1", "train.mesh_fsdp=1", *overrides])
    device = jax.devices()[0]
    mesh = parallel.make_mesh(1, 1, devices=[device])
    optimizer = make_optimizer(cfg.train)
    shardings = state_shardings(abstract_state(cfg, optimizer), mesh)
    t0 = time.perf_counter()
    state = init_state(cfg, optimizer, shardings)
    jax.block_until_ready(state)
    init_s = time.perf_counter() - t0

    tokens = np.zeros(cfg.model.text_context, np.int32)
    tokens[:4] = (49406, 320, 1125, 49407)  # SOT, two words, EOT
    fixed_tokens = lambda texts: np.tile(tokens, (len(texts), 1))
    source = SyntheticSource(cfg, batch, num_samples=min(batch, 16), seed=0)
    batches = GlobalBatches(source, cfg, mesh, fixed_tokens, batch_size=batch)
    batch_arrays = next(batches)

    step = make_train_step(cfg, mesh, optimizer, shardings)
    t0 = time.perf_counter()
    compiled = step.lower(state, batch_arrays).compile()
    compile_s = time.perf_counter() - t0
    flops = None
    try:
        cost = compiled.cost_analysis()
        cost = cost[0] if isinstance(cost, (list, tuple)) else cost
        flops = float(cost["flops"]) if cost and "flops" in cost else None
    except Exception:  # noqa: BLE001 - not every backend reports a cost analysis
        flops = None

    for _ in range(warmup):
        state, metrics = compiled(state, batch_arrays)
    jax.block_until_ready(metrics)
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        state, metrics = compiled(state, batch_arrays)
        jax.block_until_ready(metrics)
        times.append(time.perf_counter() - t0)
    loss = float(metrics["total"])
    stats = device.memory_stats() or {}
    median = float(np.median(times))
    return {
        "device": {"platform": device.platform, "kind": device.device_kind, "count": jax.device_count()},
        "preset": preset, "batch": batch, "precision": precision, "attention_impl": attention,
        "image_size": cfg.model.image_size, "seq_len": cfg.model.seq_len, "window": cfg.data.window,
        "init_s": round(init_s, 3), "compile_s": round(compile_s, 3),
        "steps_timed": steps, "warmup_steps": warmup,
        "step_s_median": median, "step_s_mean": float(np.mean(times)), "step_s_min": float(np.min(times)),
        "samples_per_s": batch / median,
        "peak_bytes_in_use": stats.get("peak_bytes_in_use"), "bytes_limit": stats.get("bytes_limit"),
        "peak_gib": round(stats["peak_bytes_in_use"] / 2**30, 3) if "peak_bytes_in_use" in stats else None,
        "flops_per_step": flops, "tflops_per_s": flops / median / 1e12 if flops else None,
        "final_loss": loss, "loss_finite": bool(np.isfinite(loss)),
        "config": to_dict(cfg),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out_json", help="where to write the result JSON")
    p.add_argument("--preset", default="seer")
    p.add_argument("--batches", type=int, nargs="+", default=[16, 64])
    p.add_argument("--precisions", nargs="+", default=["bf16"], choices=["bf16", "fp32"])
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--attention", default="xla", choices=["xla", "cudnn"])
    p.add_argument("--set", action="append", default=[], metavar="section.field=value",
                   help="extra config override, repeatable (e.g. --set model.attn_dropout=0.0)")
    p.add_argument("--timeout", type=int, default=270, help="seconds per run before it is recorded as timed out")
    p.add_argument("--one", action="store_true", help=argparse.SUPPRESS)  # internal: a single run, JSON to stdout
    args = p.parse_args(argv)

    if args.one:
        record = one_run(args.preset, args.batches[0], args.precisions[0], args.steps, args.warmup, args.attention,
                         args.set)
        with open(args.out_json, "w") as f:
            json.dump(record, f)
        return 0

    # This process never touches the accelerator (it would take its memory): the runs report the device.
    report = {"benchmark": "train_step", "device": None, "cpu_count": os.cpu_count(), "versions": versions(),
              "git": git_commit(), "command": " ".join(sys.argv), "runs": []}
    for precision in args.precisions:
        for batch in args.batches:
            part = f"{args.out_json}.part-{batch}-{precision}"
            cmd = [sys.executable, os.path.abspath(__file__), part, "--one", "--preset", args.preset,
                   "--batches", str(batch), "--precisions", precision, "--steps", str(args.steps),
                   "--warmup", str(args.warmup), "--attention", args.attention,
                   *[a for o in args.set for a in ("--set", o)]]
            t0 = time.perf_counter()
            try:
                proc = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout)
                ok = proc.returncode == 0 and os.path.exists(part)
                if ok:
                    with open(part) as f:
                        record = json.load(f)
                    os.remove(part)
                else:
                    tail = (proc.stderr or proc.stdout)[-2000:]
                    status = "out_of_memory" if "RESOURCE_EXHAUSTED" in tail or "out of memory" in tail else "failed"
                    record = {"batch": batch, "precision": precision, "status": status, "returncode": proc.returncode,
                              "stderr_tail": tail}
            except subprocess.TimeoutExpired:
                record = {"batch": batch, "precision": precision, "status": "timed_out", "timeout_s": args.timeout}
            record.setdefault("status", "ok")
            record["wall_s"] = round(time.perf_counter() - t0, 2)
            report["runs"].append(record)
            if report["device"] is None and "device" in record:
                report["device"] = record["device"]
            if record["status"] == "ok":
                print(f"{args.preset} B={batch} {precision}: {record['step_s_median'] * 1e3:.1f} ms/step, "
                      f"{record['samples_per_s']:.1f} samples/s, peak {record['peak_gib']} GiB, "
                      f"compile {record['compile_s']:.0f} s", flush=True)
            else:
                print(f"{args.preset} B={batch} {precision}: {record['status']}", flush=True)
            with open(args.out_json, "w") as f:  # written after every run: a later failure keeps earlier ones
                json.dump(report, f, indent=2)
    print(f"wrote {args.out_json}")
    return 0 if all(r["status"] == "ok" for r in report["runs"]) else 1


if __name__ == "__main__":
    sys.exit(main())
