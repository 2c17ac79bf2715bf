"""`seer-jax bench data`: windows/s of the full pipeline on a synthetic RLDS set generated here.

The set has the playtable schema with textured 224x224 JPEG views (`seer_jax.envs.synthetic`). The
measured figure is the iterator's steady-state rate: K=10, L=13-frame windows, both views decoded,
resized, random-shift augmented and batched, action chunks normalised, counted over whole batches
after warm-up batches. For diagnosis it also times the two stages alone, decoding trajectories
(frames/s) and assembling batches from a filled pool (windows/s), and reads how busy the loader's serial
producer thread was while measured (CPU seconds per second). Results go to a JSON file with the
machine, versions, configuration and git commit.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from dataclasses import replace
from typing import get_args

from seer_jax.config import Assembly
from seer_jax.provenance import commit_label, cpu_model, package_version

DEFAULT_OUT = "experiments/results/data_throughput.json"


def _config(args):
    from seer_jax.config import get_preset

    cfg = get_preset("seer")
    model = replace(cfg.model, seq_len=args.seq_len, image_size=args.image_size)
    data = replace(cfg.data, window=args.window, shuffle_buffer=args.shuffle_buffer, assembly=args.assembly)
    return replace(cfg, model=model, data=data)


def run(args) -> dict:
    """Generate the set, measure, return (and write) the result dict."""
    from data_pipelines.loader import from_directory
    from data_pipelines.source_tfds import TfdsSource
    from seer_jax.data_specs import loader_spec
    from seer_jax.envs.synthetic import write_synthetic

    workers = args.workers or os.cpu_count()
    load_before = os.getloadavg()
    root = args.data_dir or tempfile.mkdtemp(prefix="seer_bench_")
    name = f"bench_{args.episodes}x{args.steps}_{args.image_size}"
    t0 = time.perf_counter()
    if not os.path.exists(os.path.join(root, name)):
        write_synthetic(root, name, args.episodes, args.steps, args.image_size, seed=0, workers=workers,
                        num_shards=max(1, min(args.episodes, 2 * workers)))
    gen_s = time.perf_counter() - t0
    cfg = _config(args)
    path = os.path.join(root, name)
    result: dict = {"generate_s": round(gen_s, 2)}
    try:
        # Stage 1: decoding trajectories alone (frames/s, both views).
        src = TfdsSource(path, image_size=args.image_size, num_workers=workers)
        t0, frames = time.perf_counter(), 0
        for item in src.read(src.positions):
            frames += len(item.trajectory)
        result["decode_frames_per_s"] = round(frames / (time.perf_counter() - t0), 1)
        # The whole iterator, steady state.
        it = from_directory(path, loader_spec(cfg), batch_size=args.batch, process_index=0, process_count=1,
                            num_workers=workers)
        result["assembly"] = it.assembly
        for _ in range(args.warmup_batches):
            next(it)
        producer = time.pthread_getcpuclockid(it._thread.ident)  # the thread's CPU-time clock
        t0, windows, batches = time.perf_counter(), 0, 0
        cpu0 = time.clock_gettime(producer)
        while time.perf_counter() - t0 < args.seconds or batches < 2:
            windows += len(next(it)["instruction"])
            batches += 1
        elapsed = time.perf_counter() - t0
        # The producer thread (draws, the pools' refills, the batches' small arrays) is serial: at 1.0 it
        # bounds the rate whatever the cores.
        producer_busy = (time.clock_gettime(producer) - cpu0) / elapsed
        result.update(windows_per_s=round(windows / elapsed, 1), windows=windows, batches=batches,
                      elapsed_s=round(elapsed, 2), producer_cpu_fraction=round(producer_busy, 3),
                      counts=it.counts())
        # Stage 2: assembling batches from the filled pool, with refills off (no decoding while timed).
        it._stop()
        pool = it.pools[0]
        pool._fill()
        # A small set may have few windows left in its pool: read more episodes (timing only, so an
        # episode may be in it twice), at most one epoch's worth.
        for _ in range(len(pool.source)):
            if sum(e.left for e in pool.entries) >= 3 * args.batch:
                break
            pool._pull()
        pool.capacity = 0
        built = max(0, min(20, sum(e.left for e in pool.entries) // args.batch - 1))
        t0 = time.perf_counter()
        for _ in range(built):
            it._build()
        result["assemble_windows_per_s"] = round(built * args.batch / (time.perf_counter() - t0), 1) if built else None
        it.close()
    finally:
        if not args.keep and not args.data_dir:
            shutil.rmtree(root, ignore_errors=True)
    report = {
        "benchmark": "seer-jax bench data",
        "device": {"cpu_count": os.cpu_count(), "workers": workers, "cpu": cpu_model(),
                   "platform": platform.platform(), "python": platform.python_version(),
                   "load_average_before": [round(x, 2) for x in load_before],
                   "load_average_after": [round(x, 2) for x in os.getloadavg()]},
        "versions": {p: package_version(p) for p in ("numpy", "tensorflow", "tensorflow-cpu", "tensorflow-datasets",
                                              "pillow", "jax")},
        "config": {"seq_len": args.seq_len, "window": args.window, "image_size": args.image_size,
                   "views": 2, "batch": args.batch, "episodes": args.episodes, "steps": args.steps,
                   "seconds": args.seconds, "warmup_batches": args.warmup_batches,
                   "shuffle_buffer": args.shuffle_buffer, "rgb_pad": cfg.data.rgb_pad,
                   "gripper_pad": cfg.data.gripper_pad, "shift_mode": cfg.data.shift_mode,
                   "normalization": cfg.data.normalization, "assembly": cfg.data.assembly},
        "git_commit": commit_label(),
        "result": result,
    }
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as f:
            json.dump(report, f, indent=1)
    return report


def add_arguments(p: argparse.ArgumentParser, with_out: bool = True) -> None:
    if with_out:
        p.add_argument("--out", default=DEFAULT_OUT, help=f"JSON result path (default {DEFAULT_OUT})")
    p.add_argument("--episodes", type=int, default=48, help="synthetic episodes")
    p.add_argument("--steps", type=int, default=100, help="steps per episode")
    p.add_argument("--image-size", type=int, default=224, help="side of the generated JPEG views")
    p.add_argument("--seq-len", type=int, default=10, help="K")
    p.add_argument("--window", type=int, default=13, help="L frames per window (K + n)")
    p.add_argument("--batch", type=int, default=64, help="windows per batch")
    p.add_argument("--seconds", type=float, default=30.0, help="measuring time after warm-up")
    p.add_argument("--warmup-batches", type=int, default=3, help="batches drawn before measuring")
    p.add_argument("--shuffle-buffer", type=int, default=10_000, help="pool size in frames")
    p.add_argument("--workers", type=int, default=0, help="threads for decoding, and threads or processes for "
                                                          "batching (0 = all cores)")
    p.add_argument("--assembly", choices=get_args(Assembly), default="auto",
                   help="who writes the crops (data.assembly)")
    p.add_argument("--data-dir", default=None, help="generate (or reuse) the set here instead of a temp dir")
    p.add_argument("--keep", action="store_true", help="keep the generated temp set")


def _main(args) -> int:
    report = run(args)
    r = report["result"]
    print(f"{r['windows_per_s']} windows/s on {report['device']['workers']} workers "
          f"(decode {r['decode_frames_per_s']} frames/s, assemble {r['assemble_windows_per_s']} windows/s, "
          f"producer thread {r['producer_cpu_fraction']:.0%} busy); wrote {args.out}")
    return 0


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Adds `data` to `seer-jax bench`'s subcommands."""
    p = subparsers.add_parser("data", help="data pipeline windows/s on a synthetic RLDS set")
    add_arguments(p)
    p.set_defaults(func=_main)
    return p
