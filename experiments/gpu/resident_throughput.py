"""Training throughput from a resident data set vs the TFDS loader: samples/s of whole train steps, data included.

    python experiments/gpu/resident_throughput.py --data BUILDER_DIR [--preset small] [--batch-size 32]
        [--steps 30] [--warmup 3] [--modes resident,tfds] [--repeats 2] [--out FILE] [section.field=value ...]
    # on a machine without TensorFlow: decode here once, then time there from the saved arrays
    python experiments/gpu/resident_throughput.py --data BUILDER_DIR --save-decoded set.npz --modes none
    python experiments/gpu/resident_throughput.py --decoded set.npz --modes resident,step_only --batch-size 1024

Each run builds its data as `seer-jax train` does (`seer_jax.train.loop.open_source` with data.resident=on or
off, `seer_jax.train.data.global_batches` and `fused_step`), initialises the train state, runs --warmup steps
(compiling), then times --steps steps and waits for the last one's metrics: samples/s = steps x batch / time.
Modes, run in turn --repeats times (resident, tfds, resident, tfds, ...) so that a shared machine's load
falls on all of them:
  resident           the resident set, its batch gathered inside the train step's jitted call
  resident_separate  the resident set, its batch made by its own jitted call before the step
  tfds               the TFDS loader (`data_pipelines.loader.make_iterator`, data.resident=off)
  step_only          the same train step on one batch kept on the devices: what no input can beat
  resident_data, tfds_data   the batches alone (no train step), each waited for
The JSON (--out, else $OUT/resident_throughput.json) has every run, device, versions, config and commit.
The device copy of the repository has no .git: pass SEER_JAX_COMMIT=<sha>.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time
from pathlib import Path

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)

MODES = ("resident", "resident_separate", "tfds", "step_only", "resident_data", "tfds_data")


def open_data(cfg, mode: str, args, batch_size: int):
    """(source, seconds to open it): the resident set (decoded, or loaded from --decoded) or the loader."""
    from seer_jax.config import override
    from seer_jax.data_specs import loader_spec
    from seer_jax.train.loop import open_source
    from seer_jax.train.resident import ResidentSource

    t0 = time.perf_counter()
    tfds = mode.startswith("tfds")
    if not tfds and args.decoded:
        src = ResidentSource.load(args.decoded, loader_spec(cfg), batch_size, cfg.data.seed,
                                  windows_per_clip=cfg.data.windows_per_clip)
    else:
        cfg = override(cfg, [f"data.resident={'off' if tfds else 'on'}"])
        src = open_source(cfg, "train", batch_size, 0, 1, cfg.data.seed)
    return src, time.perf_counter() - t0


def run(cfg, mode: str, args) -> dict:
    import jax

    from seer_jax import parallel
    from seer_jax.train.data import fused_step, global_batches, per_host_batch_size
    from seer_jax.train.optimizer import make_optimizer
    from seer_jax.train.state import abstract_state, init_state, state_shardings
    from seer_jax.train.step import make_train_step
    from seer_jax.train.text import InstructionTokenizer

    load_before = os.getloadavg()[0]
    mesh = parallel.mesh_from_config(cfg.train)
    optimizer = make_optimizer(cfg.train)
    shardings = state_shardings(abstract_state(cfg, optimizer), mesh)
    state = init_state(cfg, optimizer, shardings)
    B = per_host_batch_size(cfg)
    source, open_s = open_data(cfg, mode, args, B)
    try:
        batches = global_batches(source, cfg, mesh, InstructionTokenizer(None, cfg.model.text_context))
        step = make_train_step(cfg, mesh, optimizer, shardings)
        inputs = batches
        if mode.endswith("_data"):  # the batches alone: the step returns the state and the batch
            step = lambda st, batch: (st, batch)  # noqa: E731
        if mode == "resident":
            step, inputs = fused_step(batches, step, shardings)
        elif mode == "step_only":
            inputs = itertools.repeat(next(batches))
        t0 = time.perf_counter()
        for _ in range(args.warmup):
            state, metrics = step(state, next(inputs))
        jax.block_until_ready(metrics)
        warm_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        for _ in range(args.steps):
            state, metrics = step(state, next(inputs))
        jax.block_until_ready(metrics)
        elapsed = time.perf_counter() - t0
        meta = getattr(source, "metadata", None)
    finally:
        close = getattr(source, "close", None)
        if close is not None:
            close()
    out = {"mode": mode, "samples_per_s": args.steps * cfg.train.batch_size / elapsed,
           "step_ms": elapsed / args.steps * 1e3, "steps_timed": args.steps, "warmup": args.warmup,
           "warmup_s": warm_s, "open_data_s": open_s, "load_avg_1m": [load_before, os.getloadavg()[0]]}
    if not mode.endswith("_data"):
        out["loss_last"] = float(metrics["total"])
    if isinstance(meta, dict) and "resident" in meta:
        out["resident"] = {k: meta["resident"][k] for k in ("placement", "bytes", "frames", "windows")}
    if mode.startswith("tfds"):
        out["loader"] = {"assembly": source.assembly, "num_workers": source.num_workers}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("--data", help="a TFDS builder directory (e.g. from `seer-jax data build-sim`)")
    p.add_argument("--decoded", help="an .npz from --save-decoded: the resident modes read it (no TensorFlow)")
    p.add_argument("--save-decoded", help="write the decoded resident set of --data here")
    p.add_argument("--save-uncompressed", action="store_true",
                   help="--save-decoded without deflate, for an xz pass over the file (playtable_resident.sh prepare)")
    p.add_argument("--split", default="train", help="the split --save-decoded decodes (e.g. 'train[:95%%]')")
    p.add_argument("--preset", default="small")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--modes", default="resident,tfds", help=f"comma-separated of {MODES}, or 'none'")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--out", help="result JSON (default $OUT/resident_throughput.json)")
    p.add_argument("overrides", nargs="*", help="config overrides section.field=value")
    args = p.parse_args(argv)
    modes = [] if args.modes == "none" else args.modes.split(",")
    bad = [m for m in modes if m not in MODES]
    if bad or not (args.data or args.decoded):
        p.error(f"unknown mode(s) {bad}" if bad else "give --data or --decoded")
    if any(m.startswith("tfds") for m in modes) and not args.data:
        p.error("mode tfds reads --data")

    from dataclasses import replace

    from seer_jax.provenance import environment
    from seer_jax.config import get_preset, override, to_dict

    cfg = get_preset(args.preset)
    cfg = replace(cfg, model=replace(cfg.model, image_size=args.image_size),
                  data=replace(cfg.data, datasets=(args.data or "decoded",)),
                  train=replace(cfg.train, batch_size=args.batch_size, grad_accum=1))
    cfg = override(cfg, list(args.overrides))
    if args.save_decoded:
        from seer_jax.train.resident import open_resident

        t0 = time.perf_counter()
        src = open_resident(override(cfg, ["data.resident=on"]), args.split, args.batch_size, 0, 1, cfg.data.seed)
        print(f"decoded {len(src.arrays['frames'])} frames in {time.perf_counter() - t0:.1f} s; wrote "
              f"{src.save(args.save_decoded, compress=not args.save_uncompressed)}", flush=True)
    runs = []
    for r in range(args.repeats if modes else 0):
        for mode in modes:
            result = {"repeat": r, **run(cfg, mode, args)}
            print(json.dumps(result), flush=True)
            runs.append(result)
    if not runs:
        return 0
    summary = {m: [x["samples_per_s"] for x in runs if x["mode"] == m] for m in modes}
    report = {"kind": "train_resident_vs_tfds", **environment(), "cpu_count": os.cpu_count(),
              "config": {"preset": args.preset, "batch_size": args.batch_size, "image_size": args.image_size,
                         "data": args.data, "decoded": args.decoded, "modes": modes, "repeats": args.repeats,
                         "overrides": list(args.overrides), "full": to_dict(cfg)},
              "samples_per_s": summary, "runs": runs}
    out = args.out or os.path.join(os.environ.get("OUT", "."), "resident_throughput.json")
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_text(json.dumps(report, indent=2, default=str))
    print(json.dumps({"samples_per_s": summary, "out": out}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
