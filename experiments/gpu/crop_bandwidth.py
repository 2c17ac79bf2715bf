"""How fast this host can do the data loader's core copy: random-shift crops of padded frames into a batch.

  python experiments/gpu/crop_bandwidth.py --out experiments/results/crop_bandwidth_2cpu.json [--workers 1,2,4]

`SeerIterator._fill_frames` copies, for every window, L = 13 frames of each of two views: a 224 x 224 crop
at a random offset out of a padded (244 or 232 px) decoded frame, into the batch's image array. This script
does only that copy, from a pool of padded frames into a destination of `--batch` windows, with 1..N
workers: threads (the loader's way; every crop releases and retakes the GIL) and forked processes
(no GIL: the host's memory system alone). Two destinations:
  cache   one window's frames (3.9 MB), rewritten: the copy rate when the destination stays in cache
  batch   a whole batch (B=256: 1 GB), each window written once per pass: the loader's case
Each pass is timed after a first pass that touches the destination. The batch rate bounds the loader's
assembly stage (`assemble_windows_per_s` of `seer-jax bench data`) from above on the same host. If
processes scale with workers and threads do not, the GIL is the limit; if neither scales, memory bandwidth.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import sys
import threading
import time
from multiprocessing import shared_memory
from pathlib import Path

import numpy as np

S, PAD = 224, 10


def crops(dst: np.ndarray, pool: np.ndarray, windows: range, length: int, seed: int) -> None:
    """Fill dst[w % len(dst)] for each window w with `length` frames x 2 views cropped from `pool`."""
    rng = np.random.default_rng(seed)
    frames = rng.integers(0, len(pool), (len(windows), length, 2))
    offs = rng.integers(0, 2 * PAD + 1, (len(windows), length, 2, 2))
    for j, w in enumerate(windows):
        out = dst[w % len(dst)]
        for i in range(length):
            for v in range(2):
                oy, ox = offs[j, i, v]
                out[i, v] = pool[frames[j, i, v], oy:oy + S, ox:ox + S]


def _worker(start, done, dst_name, shape, pool, windows, length, passes) -> None:
    """A process worker: maps the destination once, then one pass per round of the two barriers."""
    shm = shared_memory.SharedMemory(name=dst_name)
    try:
        dst = np.ndarray(shape, np.uint8, buffer=shm.buf)
        for p in range(passes):
            start.wait()
            crops(dst, pool, windows, length, p * 1000 + windows.start)
            done.wait()
    finally:
        shm.close()


def rate(dst: np.ndarray, pool: np.ndarray, windows: int, length: int, workers: int, passes: int,
         mode: str) -> dict:
    """Windows/s and GB/s written of `passes` timed passes of `windows` windows split over `workers`
    threads or processes (`mode`), after one untimed pass that touches the destination. Process workers
    are forked once (the pool is inherited) and write into a destination in shared memory."""
    step = -(-windows // workers)
    ranges = [range(lo, min(lo + step, windows)) for lo in range(0, windows, step)]
    times = []
    if mode == "threads":
        for p in range(passes + 1):
            ts = [threading.Thread(target=crops, args=(dst, pool, r, length, p * 1000 + r.start)) for r in ranges]
            t = time.perf_counter()
            for th in ts:
                th.start()
            for th in ts:
                th.join()
            times.append(time.perf_counter() - t)
    else:
        ctx = mp.get_context("fork")
        shm = shared_memory.SharedMemory(create=True, size=dst.nbytes)
        start, done = ctx.Barrier(len(ranges) + 1), ctx.Barrier(len(ranges) + 1)
        procs = [ctx.Process(target=_worker, args=(start, done, shm.name, dst.shape, pool, r, length, passes + 1))
                 for r in ranges]
        try:
            for pr in procs:
                pr.start()
            for _ in range(passes + 1):
                start.wait()
                t = time.perf_counter()
                done.wait()
                times.append(time.perf_counter() - t)
            for pr in procs:
                pr.join()
        finally:
            shm.close()
            shm.unlink()
    best = min(times[1:])
    return {"mode": mode, "workers": workers, "windows_per_s": round(windows / best, 1),
            "gb_per_s_written": round(windows * length * 2 * S * S * 3 / best / 1e9, 2),
            "pass_s": [round(t, 3) for t in times[1:]]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--workers", default=None, help="comma-separated worker counts (default 1,2,4,... to the CPUs)")
    ap.add_argument("--modes", default="threads,processes")
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--length", type=int, default=13, help="frames per window (seer: K=10 + 3 future)")
    ap.add_argument("--pool-frames", type=int, default=4000, help="padded frames to crop from (both views)")
    ap.add_argument("--passes", type=int, default=3)
    args = ap.parse_args(argv)
    cpus = os.cpu_count() or 1
    workers = ([int(t) for t in args.workers.split(",")] if args.workers
               else sorted({min(cpus, 2 ** i) for i in range(cpus.bit_length() + 1)}))
    pool = np.random.default_rng(0).integers(0, 256, (args.pool_frames, S + 2 * PAD, S + 2 * PAD, 3), np.uint8)
    results = {}
    for name, windows_in_dst in (("cache", 1), ("batch", args.batch)):
        dst = np.empty((windows_in_dst, args.length, 2, S, S, 3), np.uint8)
        results[name] = []
        for mode in args.modes.split(","):
            for w in workers:
                results[name].append(rate(dst, pool, args.batch, args.length, w, args.passes, mode))
                print(name, json.dumps(results[name][-1]), flush=True)
    from seer_jax.provenance import source_commit  # imports JAX, which must not be loaded before the forks

    commit, dirty = source_commit()
    report = {"benchmark": "crop_bandwidth", "cpu_count": cpus, "platform": platform.platform(),
              "python": platform.python_version(), "numpy": np.__version__, "commit": commit, "dirty": dirty,
              "config": {"batch": args.batch, "length": args.length, "views": 2, "size": S, "pad": PAD,
                         "pool_frames": args.pool_frames, "passes": args.passes},
              "results": results}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
