"""One results JSON for the training seeds of one row: `playtable_resident.sh evaluate`'s RUNS_DIR/NAME_sSEED/
run directories and their NAME_sSEED.eval.json files.

    python experiments/seeds_record.py --runs RUNS_DIR --name NAME --what "..." --data "..." --command "..." \
        --out experiments/results/NAME.json

`runs`: one entry per seed and evaluated variant (as `learning_record.py` keeps them); `training`: each seed's
device, wall time, samples/s and validation rows (decision-step losses included); `summary`, per variant: each
seed's Avg. Len and first-subtask success, their mean and sample standard deviation, and the attempts and
successes of every task and the attempts that did another task than the one asked, summed over the seeds.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from learning_record import KEPT, variant_runs  # noqa: E402


def seed_of(run_dir: Path, name: str) -> int | str:
    seed = run_dir.name[len(name) + 2:]
    return int(seed) if seed.isdigit() else seed


def training_entry(run_dir: Path) -> dict:
    """What one seed's training run reports: its validation rows and last samples/s from metrics.jsonl, with
    device, versions, commit and wall time from resident_train.json where `resident_train.py` ran."""
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines() if line.strip()]
    entry = {"validation": [r for r in rows if r.get("split") == "val"],
             "samples_per_s_last": [r["samples_per_s"] for r in rows if "samples_per_s" in r][-5:]}
    report = run_dir / "resident_train.json"
    if report.exists():
        r = json.loads(report.read_text())
        entry = {"device": r.get("device"), "jax": r.get("jax"), "commit": r.get("commit"), "wall_s": r.get("wall_s"),
                 **entry}
    return entry


def summary(runs: list[dict]) -> dict:
    out = {}
    for variant in dict.fromkeys(r["variant"] for r in runs):
        rows = [r for r in runs if r["variant"] == variant]
        lens = {r["train_seed"]: r["avg_len"] for r in rows}
        first = {r["train_seed"]: r["success_at_length"]["1"] for r in rows}
        tasks: dict[str, dict[str, int]] = {}
        for r in rows:
            for task, t in sorted(r["per_task"].items()):
                acc = tasks.setdefault(task, {"attempts": 0, "successes": 0})
                acc["attempts"] += t["attempts"]
                acc["successes"] += t["successes"]
        out[variant] = {
            "first_subtask_by_seed": first, "first_subtask_mean": statistics.mean(first.values()),
            "avg_len_by_seed": lens, "avg_len_mean": statistics.mean(lens.values()),
            "avg_len_seed_sd": statistics.stdev(lens.values()) if len(lens) > 1 else None,
            "per_task_all_seeds": tasks,
            "attempts_all_seeds": sum(r["asked_vs_done"]["attempts"] for r in rows),
            "attempts_other_task_all_seeds": sum(r["asked_vs_done"]["other_task"] for r in rows)}
    return out


def main(argv=None) -> int:
    from seer_jax.provenance import environment

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", required=True, help="RUNS_DIR of `playtable_resident.sh evaluate`")
    p.add_argument("--name", required=True, help="the row's NAME (run directories NAME_sSEED)")
    p.add_argument("--what", required=True, help="one sentence: what was trained and evaluated")
    p.add_argument("--data", required=True, help="how the training data was built (the commands)")
    p.add_argument("--command", required=True, help="the training and evaluation commands")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    root = Path(args.runs)
    dirs = sorted((d for d in root.glob(f"{args.name}_s*") if d.is_dir() and (root / f"{d.name}.eval.json").exists()),
                  key=lambda d: d.name)
    if not dirs:
        raise SystemExit(f"no {args.name}_sSEED run with a {args.name}_sSEED.eval.json in {root}")
    runs, training, config = [], [], None
    for d in dirs:
        seed = seed_of(d, args.name)
        cfg = json.loads((d / "config.json").read_text())
        config = config or cfg
        step = max(int(s.name) for s in (d / "checkpoints").iterdir() if s.name.isdigit())
        for r in variant_runs(json.loads((root / f"{d.name}.eval.json").read_text())):
            runs.append({"train_step": step, "train_seed": seed, **{k: r[k] for k in KEPT if k in r}})
        training.append({"train_seed": seed, **training_entry(d)})
    record = {"what": args.what, "evaluation_environment": environment(), "data": args.data,
              "command": args.command, "config": config, "training": training, "runs": runs,
              "summary": summary(runs)}
    Path(args.out).write_text(json.dumps(record, indent=2, default=str))
    for variant, s in record["summary"].items():
        print(f"{variant}: Avg. Len {s['avg_len_by_seed']} mean {s['avg_len_mean']:.3f}, "
              f"first subtask {s['first_subtask_mean']:.3f}, other task {s['attempts_other_task_all_seeds']}"
              f"/{s['attempts_all_seeds']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
