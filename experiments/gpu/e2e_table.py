"""The end-to-end ablation table and plot from `playtable_e2e.sh`'s `e2e_summary.json` (one or more).

  python experiments/gpu/e2e_table.py e2e_summary.json [more.json ...] --plot ablations.png \
      [--losses RUNS_DIR losses.png]

One row per run: Avg. Len with its 95 % confidence interval (as `eval sim` reports it), and the success
rate at chain lengths 1..5, each with a 95 % normal-approximation interval over the chains. `--losses`
plots each run's training losses from RUNS_DIR/<run>/metrics.jsonl.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

ROWS = {  # run -> (what it is, from scratch or pretrained, share of the fine-tuning demonstrations)
    "bc": ("(a) no foresight objective", "scratch", "100 %"),
    "noinvfrs": ("(b) foresight, [INV] does not attend [FRS]", "scratch", "100 %"),
    "full": ("(c) full Seer", "scratch", "100 %"),
    "full_pt": ("(c) full Seer", "play pretraining", "100 %"),
    "full_10": ("(c) full Seer", "scratch", "10 %"),
    "full_pt_10": ("(c) full Seer", "play pretraining", "10 %"),
}


def success_with_ci(completed: np.ndarray, length: int) -> tuple[float, float]:
    """Share of chains that completed at least `length` subtasks, and the half-width of its 95 % interval."""
    p = float(np.mean(completed >= length))
    return p, 1.96 * float(np.sqrt(p * (1 - p) / len(completed)))


def table(runs: dict) -> str:
    head = ("| run | model | init | demos | Avg. Len (95 % CI) | "
            + " | ".join(f"{i}/5" for i in range(1, 6)) + " |")
    lines = [head, "|" + "---|" * 10]
    for name in [r for r in ROWS if r in runs] + sorted(set(runs) - set(ROWS)):
        r = runs[name]
        what, init, share = ROWS.get(name, (name, "?", "?"))
        lo, hi = r["avg_len_ci95"]
        completed = np.asarray(r["completed"])
        cells = [f"{p * 100:.1f} ± {h * 100:.1f}" for p, h in (success_with_ci(completed, i) for i in range(1, 6))]
        lines.append(f"| `{name}` | {what} | {init} | {share} | {r['avg_len']:.3f} ({lo:.3f}–{hi:.3f}) | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(runs: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r for r in ROWS if r in runs] + sorted(set(runs) - set(ROWS))
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 3.8))
    avg = np.array([runs[n]["avg_len"] for n in names])
    ci = np.array([runs[n]["avg_len_ci95"] for n in names])
    ax0.bar(names, avg, yerr=[avg - ci[:, 0], ci[:, 1] - avg], capsize=4, color="tab:blue")
    ax0.set_ylabel("Avg. Len (variant D)")
    ax0.tick_params(axis="x", rotation=30)
    for n in names:
        completed = np.asarray(runs[n]["completed"])
        p, h = np.array([success_with_ci(completed, i) for i in range(1, 6)]).T
        ax1.errorbar(range(1, 6), p * 100, yerr=h * 100, marker="o", capsize=3, label=n)
    ax1.set_xlabel("tasks completed in a row")
    ax1.set_ylabel("success (%)")
    ax1.set_xticks(range(1, 6))
    ax1.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def plot_losses(runs: list[str], runs_dir: str, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.5))
    for name in runs:
        rows = [json.loads(line) for line in open(f"{runs_dir}/{name}/metrics.jsonl") if line.strip()]
        train = [r for r in rows if r.get("split") == "train"]
        for ax, key in zip(axes, ("arm", "gripper", "image")):
            pts = [(r["step"], r[key]) for r in train if key in r]
            if pts:
                ax.plot(*zip(*pts), label=name, lw=1)
    for ax, key in zip(axes, ("arm (smooth L1)", "gripper (BCE)", "foresight image (MSE)")):
        ax.set_title(key)
        ax.set_yscale("log")
        ax.set_xlabel("step")
        if ax.lines:
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("summary", nargs="+", help="summaries whose runs make the table (a run name once only)")
    ap.add_argument("--plot", help="write the ablation plot (PNG) here")
    ap.add_argument("--losses", nargs=2, metavar=("RUNS_DIR", "PNG"), help="plot the runs' training losses")
    args = ap.parse_args()
    runs: dict = {}
    for path in args.summary:
        new = json.load(open(path))["runs"]
        if set(new) & set(runs):
            raise SystemExit(f"{path}: runs {sorted(set(new) & set(runs))} are already in an earlier summary")
        runs.update(new)
    print(table(runs))
    if args.plot:
        plot(runs, args.plot)
    if args.losses:
        plot_losses(sorted(runs), *args.losses)


if __name__ == "__main__":
    main()
