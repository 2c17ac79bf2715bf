"""One results JSON for a training run and the `eval sim --json` files of its checkpoints.

    python experiments/learning_record.py --run RUN_DIR --eval 400=ev400.json --eval 1600=ev1600.json \
        --what "..." --data "seer-jax data build-sim ..." --out experiments/results/NAME.json

Each `--eval STEP=FILE` adds one `runs` entry per evaluated variant (the file's first variant and its
`other_variants`), tagged with the checkpoint's step and the training seed; the run's config and its
validation rows (decision-step losses included) come from RUN_DIR/config.json and metrics.jsonl.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

KEPT = ("variant", "avg_len", "avg_len_ci95", "success_at_length", "success_given_previous", "per_task",
        "asked_vs_done", "num_chains", "max_steps", "seed", "image_size", "render_backend", "tasks", "wall_s")


def variant_runs(evaluation: dict) -> list[dict]:
    """The evaluated variants of one `eval sim --json` file, each as a flat record."""
    first = {k: v for k, v in evaluation.items() if k != "other_variants"}
    return [first, *evaluation.get("other_variants", {}).values()]


def main(argv=None) -> int:
    from seer_jax.provenance import environment
    from seer_jax.config import from_json, to_dict

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, help="the training run directory (config.json, metrics.jsonl)")
    p.add_argument("--eval", action="append", default=[], metavar="STEP=FILE", help="a checkpoint's eval sim JSON")
    p.add_argument("--what", required=True, help="one sentence: what was trained and evaluated")
    p.add_argument("--data", required=True, help="how the training data was built (the command)")
    p.add_argument("--note", help="where commit and time differ from the run's, say so here (commit_note)")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    run = Path(args.run)
    cfg = from_json((run / "config.json").read_text())
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]
    runs = []
    for item in args.eval:
        step, _, path = item.partition("=")
        if not step.isdigit() or not path:
            raise SystemExit(f"--eval {item!r} must look like STEP=FILE")
        for r in variant_runs(json.loads(Path(path).read_text())):
            runs.append({"train_step": int(step), "train_seed": cfg.train.seed,
                         **{k: r[k] for k in KEPT if k in r}})
    record = {**environment(), "what": args.what, "data": args.data, "train_seed": cfg.train.seed,
              "config": to_dict(cfg), "validation": [r for r in rows if r.get("split") == "val"], "runs": runs}
    if args.note:
        record["commit_note"] = args.note
    Path(args.out).write_text(json.dumps(record, indent=2, default=str))
    print(f"{args.out}: {len(runs)} runs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
