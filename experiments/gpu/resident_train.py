"""`seer-jax train` on a machine without TensorFlow: the train and validation splits read from decoded sets.

    # here (TensorFlow): decode each split once
    python experiments/gpu/resident_throughput.py --data DIR [section.field=value ...] --save-decoded train.npz --modes none
    # there: train, then pack the checkpoint for the trip back
    python experiments/gpu/resident_train.py --train train.npz [--val val.npz] --out RUN [--preset small]
        [--image-size 64] [--pack $OUT/ckpt] [--weights 1,1,0] section.field=value ...

The run is `seer_jax.train.loop.train` with one change: its data sources are `ResidentSource.load` of the
decoded sets (the window, image size, normalisation and language must be those they were decoded for), so
the checkpoint, its norm stats and dataset specs and metrics.jsonl are what `seer-jax train` writes; there is
no TensorBoard log (the GPU image has no tensorboardX). --pack writes the newest checkpoint without its
optimizer state (all `eval sim`, `export` and `serve` read) as .tar pieces of at most 15 MB:
`cat ckpt.tar.* | tar x` rebuilds it.
The device copy of the repository has no .git: pass SEER_JAX_COMMIT=<sha>.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)


def pack(run_dir: Path, prefix: str, piece_bytes: int = 15_000_000) -> list[str]:
    """The newest checkpoint of `run_dir`, less `train_state` (the optimizer moments), as tar pieces."""
    steps = sorted((p for p in (run_dir / "checkpoints").iterdir() if p.name.isdigit()), key=lambda p: int(p.name))
    newest = steps[-1]
    Path(prefix).parent.mkdir(parents=True, exist_ok=True)
    tar = subprocess.run(["tar", "c", "-C", str(run_dir), "--exclude", "train_state", "config.json", "metrics.jsonl",
                          f"checkpoints/{newest.name}"], check=True, capture_output=True).stdout
    names = []
    for i in range(0, len(tar), piece_bytes):
        names.append(f"{prefix}.tar.{i // piece_bytes:02d}")
        Path(names[-1]).write_bytes(tar[i:i + piece_bytes])
    return names


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("--train", required=True, help="the decoded train split (.npz)")
    p.add_argument("--val", help="the decoded validation split (.npz); without it, no validation")
    p.add_argument("--out", required=True, help="the run directory")
    p.add_argument("--preset", default="small")
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--pack", help="also write the newest checkpoint as PACK.tar.NN pieces")
    p.add_argument("--weights", help="comma-separated mixture weights, one per data set of --train "
                                     "(`ResidentSource.reweigh`; 0 leaves one out); default: as decoded")
    p.add_argument("overrides", nargs="*", help="config overrides section.field=value")
    args = p.parse_args(argv)

    from dataclasses import replace

    from seer_jax.config import get_preset, override, to_dict
    from seer_jax.data_specs import loader_spec
    from seer_jax.provenance import environment
    from seer_jax.train.loop import train
    from seer_jax.train.resident import ResidentSource

    cfg = get_preset(args.preset)
    cfg = override(replace(cfg, model=replace(cfg.model, image_size=args.image_size)), list(args.overrides))
    if not args.val:
        cfg = override(cfg, ["train.eval_every=0"])
    files = {"train": args.train, "val": args.val}
    weights = [float(w) for w in args.weights.split(",")] if args.weights else None

    def make_source(cfg, split, batch_size, process_index, process_count, seed, stats=None):
        if process_count != 1:
            raise SystemExit("resident_train.py runs on one process")
        return ResidentSource.load(files[split], loader_spec(cfg), batch_size, seed, augment=split == "train",
                                   windows_per_clip=cfg.data.windows_per_clip, weights=weights)

    t0 = time.perf_counter()
    result = train(cfg, args.out, make_source=make_source, train_split="train", val_split="val", progress=False,
                   tensorboard=False)
    wall = time.perf_counter() - t0
    report = {"kind": "resident_train", **environment(), "wall_s": wall, "result": result,
              "config": {"train": args.train, "val": args.val, "preset": args.preset, "image_size": args.image_size,
                         "weights": weights, "overrides": list(args.overrides), "full": to_dict(cfg)}}
    if args.pack:
        report["pieces"] = pack(Path(args.out), args.pack)
    out = Path(args.out) / "resident_train.json"
    out.write_text(json.dumps(report, indent=2, default=str))
    print(json.dumps({"wall_s": wall, "step": result["step"], "val": result.get("val"), "out": str(out)}, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
