"""`seer-jax demo`: the whole system on a CPU, end to end, with honest numbers.

1. build a small MJX playtable data set (expert demonstrations on variants A-C, rendered, written as RLDS)
2. train the `small` Seer preset on it through the data pipelines and the sharded train loop
3. evaluate it batched with the chained CALVIN protocol on the unseen variant D, next to the scripted
   experts (the ceiling) and a no-op policy (the floor) on the same chains
4. write `report.md` with loss curves, foresight predictions beside the true future frames, per-task
   success and a rollout GIF
Defaults fit a 2-core CPU in about 15 minutes; every stage takes its size from the flags.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from seer_jax.config import get_preset, override, to_dict


# The demo's task set: the articulated objects (drawer, sliding door, switch, button), 8 of the 33 tasks,
# so that a CPU-sized model trained for minutes sees each task often; `--tasks all` uses all 33.
DEMO_TASKS = ("open_drawer", "close_drawer", "move_slider_left", "move_slider_right", "turn_on_lightbulb",
              "turn_off_lightbulb", "turn_on_led", "turn_off_led")


def _stage(name: str, timings: dict):
    class _T:
        def __enter__(self):
            print(f"\n== {name}", flush=True)
            self.t0 = time.time()

        def __exit__(self, *exc):
            timings[name] = round(time.time() - self.t0, 1)
            print(f"== {name}: {timings[name]} s", flush=True)

    return _T()


def demo_config(data_dir: str, steps: int, batch_size: int, overrides: list[str]):
    cfg = get_preset("small")
    cfg = replace(cfg, name="demo",
                  data=replace(cfg.data, datasets=(data_dir,), shuffle_buffer=2000),
                  train=replace(cfg.train, total_steps=steps, warmup_steps=max(1, steps // 20), batch_size=batch_size,
                                checkpoint_every=steps, eval_every=max(1, steps // 4), log_every=10))
    try:
        return override(cfg, overrides)
    except ValueError as e:
        raise SystemExit(f"seer-jax demo: {e}") from None


def plot_losses(metrics_file: Path, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in metrics_file.read_text().splitlines() if line.strip()]
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
    for ax, key in zip(axes, ("total", "arm", "image")):
        for split, style in (("train", "-"), ("val", "o--")):
            pts = [(r["step"], r[key]) for r in rows if r.get("split") == split and key in r]
            if pts:
                ax.plot(*zip(*pts), style, label=split)
        ax.set_title(key)
        ax.set_xlabel("step")
        ax.set_yscale("log")
        ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def foresight_figure(ckpt_dir: Path, cfg, out: Path) -> Path:
    """Predicted vs true future frames on validation windows (the model's foresight)."""
    import jax
    from PIL import Image

    from data_pipelines.loader import make_iterator
    from seer_jax.checkpoint import load_checkpoint
    from seer_jax.data_specs import loader_spec
    from seer_jax.losses import model_inputs
    from seer_jax.model.seer import Seer
    from seer_jax.model.tokenizer import load_tokenizer
    from seer_jax.train.panels import foresight_panel

    loaded = load_checkpoint(ckpt_dir)
    it = make_iterator(loader_spec(cfg), split="train[90%:]", batch_size=4, process_index=0, process_count=1, seed=1,
                       augment=False)
    try:
        batch = next(it)
    finally:
        it.close()
    m = cfg.model
    images, state = model_inputs(batch, m)
    tokens = load_tokenizer()(list(batch["instruction"]))
    out_ = jax.jit(Seer(m).apply)({"params": loaded["params"]}, images, state, text_tokens=tokens)
    targets = batch["frames"][:, cfg.data.future_steps:]
    rows = [foresight_panel(np.asarray(out_["foresight"]), targets, cfg, batch["frames"], sample=i) for i in range(2)]
    Image.fromarray(np.concatenate(rows, axis=0)).save(out)
    return out


LOSS_TERMS = ("total", "arm", "gripper", "image")
DECISION_TERMS = ("decision_arm_right", "decision_arm_wrong", "decision_arm_gap")


def _table(header: list[str], rows: list[list]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(str(c) for c in r) + " |" for r in rows)]


def _terms(metrics: dict | None, keys) -> list:
    return [f"{metrics[k]:.4f}" if metrics and isinstance(metrics.get(k), float) else "-" for k in keys]


def _chain_row(label: str, m: dict) -> list:
    lo, hi = m["avg_len_ci95"]
    return [label, f"{m['avg_len']:.2f} ({lo:.2f}-{hi:.2f})", *(f"{100 * x:.0f} %" for x in m["success_at_length"].values())]


def _what_it_does(ev: dict) -> list[str]:
    """Sentences on what the trained policy did, from its per-task and asked-vs-done records."""
    d, a = ev["seer"], ev["seer_seen"]
    first_d, first_a = d["success_at_length"]["1"], a["success_at_length"]["1"]
    lines = [f"The trained Seer completed the first subtask of {100 * first_d:.0f} % of the chains on the unseen variant D "
             f"and {100 * first_a:.0f} % on training variant {a['variant']} (the experts: "
             f"{100 * ev['expert']['success_at_length']['1']:.0f} % on D)."]
    pt = d["per_task"]
    good = [t for t, r in pt.items() if r["success_rate"] >= 0.5]
    bad = [t for t, r in pt.items() if r["success_rate"] < 0.5]
    if good:
        lines.append(f"On D it does {', '.join(good)} at least half the times it is asked.")
    if bad:
        lines.append(f"It does not reliably do {', '.join(bad)}.")
    t = d.get("asked_vs_done")
    if t:
        lines.append(f"Of {t['attempts']} subtask attempts on D, {t['other_task']} did another task than the one asked "
                     f"and {t['nothing']} did nothing the detectors recognise (table: `eval_seer/asked_vs_done.png`).")
    later = d["success_given_previous"].get("2")
    if later is not None:
        lines.append(f"A second subtask, which starts where the first ended, succeeded in {100 * later:.0f} % of the "
                     f"chains that reached it: the demonstrations all start from the home pose, so later subtasks "
                     f"start out of their distribution (`data build-sim --mode chained` writes play that does not).")
    return lines


def write_report(out: Path, summary: dict) -> Path:
    ev, tr = summary["eval"], summary["train"]
    cfg = summary["config"]
    lines = [
        "# seer-jax demo report", "",
        f"Machine: {summary['device']} ({summary['num_devices']} device(s)); jax {summary['jax']}; commit "
        f"{summary['commit']}; renderer {summary['data'].get('renderer')}.", "",
        "**How to read the numbers.** A chain is 5 subtasks asked one after another without a reset, as in CALVIN; "
        "it stops at the first failure. *Avg. Len* is the mean number of subtasks completed per chain (0 to 5), "
        "with its 95 % interval over chains; column *k* is the share of chains that completed at least *k* "
        "subtasks.", "",
        *_table(["stage", "wall time (s)"], [[k, v] for k, v in summary["timings"].items()]), "",
        "## Data", "",
        f"Tasks: {summary['tasks']}. Expert demonstrations on variants {', '.join(summary['data']['variants'])}, "
        f"{summary['data']['image_size']} px: {summary['data']['demos']['succeeded']} of "
        f"{summary['data']['demos']['attempted']} attempted demonstrations succeeded and were kept.", "",
        "## Training", "",
        f"Preset `small` ({summary['params']['trainable']:,} trainable parameters; both encoders trained, the "
        f"instruction read by `model.text_encoder={cfg['model']['text_encoder']}`), {tr['step']} steps at batch "
        f"{cfg['train']['batch_size']}, {cfg['model']['image_size']} px.", "",
        *_table(["loss", *LOSS_TERMS], [["train (last logged step)", *_terms(tr["train"], LOSS_TERMS)],
                                        ["validation (held-out episodes)", *_terms(tr["val"], LOSS_TERMS)]]), "",
        f"Rates: {tr['train'].get('samples_per_s', 0.0):.1f} samples/s at the end; learning rate "
        f"{tr['train'].get('lr', 0.0):.2e} at the last step." if tr["train"] else "", "",
        "Does the policy listen to the instruction? The arm loss at the decision steps (the first steps of an "
        "episode, before the motion gives the task away) with the right instruction and with another task's:", "",
        *_table(["", "right", "wrong", "gap"], [["validation", *_terms(tr["val"], DECISION_TERMS)]]), "",
        "![losses](losses.png)", "",
        "Foresight: each row is one validation window: input frame, true future frame, predicted future frame "
        "(both views).", "", "![foresight](foresight.png)", "",
        f"## Chained evaluation ({ev['seer']['num_chains']} chains, at most {ev['seer']['max_steps']} steps a subtask)",
        "",
        *_table(["policy", "Avg. Len (95 % CI)", *(f">= {k}" for k in range(1, 6))], [
            _chain_row("expert (scripted, the ceiling), D", ev["expert"]),
            _chain_row("**Seer, unseen variant D**", ev["seer"]),
            _chain_row(f"Seer, training variant {ev['seer_seen']['variant']}", ev["seer_seen"]),
            _chain_row("no-op (the floor), D", ev["noop"])]), "",
        *_what_it_does(ev), "",
        *_table(["task (D)", "successes / attempts"],
                [[t, f"{r['successes']} / {r['attempts']}"] for t, r in ev["seer"]["per_task"].items()]), "",
        "![per-task](eval_seer/chains.png)", "", "![asked vs done](eval_seer/asked_vs_done.png)", "",
    ]
    if ev["seer"].get("gifs"):
        lines += ["A rollout of the trained model:", "", f"![rollout]({Path(ev['seer']['gifs'][0]).relative_to(out)})", ""]
    lines += ["What to expect: these defaults fit a 2-core CPU in about 15 minutes, so the model is small and trains "
              "on a few thousand windows; it is far from the experts, completes a minority of first subtasks and "
              "rarely a second (the recorded fresh-machine runs are `experiments/results/demo_fresh_machine_cpu_*.json`). "
              "More demonstrations, steps and a larger model move it (`--episodes-per-task`, `--steps`, overrides "
              "such as `model.num_layers=...`); the GPU recipe is `experiments/gpu/playtable_e2e.sh`, and "
              "`experiments/results/playtable.md` holds what it measured.", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


def run(args: argparse.Namespace) -> int:
    import jax

    from seer_jax.provenance import environment
    from seer_jax.envs.build_data import build_dataset
    from seer_jax.envs.env import get_env
    from seer_jax.envs.render import RendererUnavailable, select_backend
    from seer_jax.evaluate.chains import evaluate_chains
    from seer_jax.evaluate.policies import make_policy
    from seer_jax.info import parameter_report
    from seer_jax.policy import Policy
    from seer_jax.train.loop import train

    out = Path(args.out).absolute()
    demo_config(str(out), args.steps, args.batch_size, list(args.overrides))  # a bad override stops here, at once
    try:
        select_backend()  # before anything is written to --out
    except RendererUnavailable as e:
        raise SystemExit(f"seer-jax demo: {e}") from None
    if out.exists() and any(out.iterdir()) and not args.overwrite:
        raise SystemExit(f"seer-jax demo: {out} is not empty; pass --overwrite or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    timings: dict = {}
    tasks = None if args.tasks == "all" else args.tasks.split(",")
    with _stage("1/4 build the playtable data set", timings):
        data = build_dataset(out / "data", variants=tuple(args.variants.split(",")),
                             episodes_per_task=args.episodes_per_task, image_size=args.image_size, seed=args.seed,
                             num_envs=args.num_envs, tasks=tasks, overwrite=True)
    cfg = demo_config(data["demos_dir"], args.steps, args.batch_size, list(args.overrides))
    cfg = replace(cfg, model=replace(cfg.model, image_size=args.image_size))
    with _stage("2/4 train Seer (preset small)", timings):
        result = train(cfg, out / "run", train_split="train[:90%]", val_split="train[90%:]", tensorboard=False)
    ckpt = out / "run" / "checkpoints"
    plot_losses(out / "run" / "metrics.jsonl", out / "losses.png")
    foresight_figure(ckpt, cfg, out / "foresight.png")
    env = get_env("D")
    ev = {}
    with _stage("3/4 evaluate on variant D", timings):
        n = min(args.num_envs, args.chains)
        policy = Policy.from_checkpoint(ckpt, num_worlds=n)
        common = dict(variant="D", num_chains=args.chains, num_envs=n, max_steps=args.max_steps, seed=args.seed,
                      image_size=args.image_size, env=env, tasks=tasks)
        ev["seer"] = evaluate_chains(policy, out_dir=out / "eval_seer", num_gifs=1, **common)
        seen = args.variants.split(",")[0]  # the same chains in a training scene: what generalising to D costs
        ev["seer_seen"] = evaluate_chains(policy, out_dir=out / f"eval_seer_{seen}",
                                          **{**common, "variant": seen, "env": get_env(seen)})
        ev["expert"] = evaluate_chains(make_policy("expert", env, seed=args.seed), out_dir=out / "eval_expert",
                                       **common)
        ev["noop"] = evaluate_chains(make_policy("noop", env), out_dir=out / "eval_noop", **common)
    with _stage("4/4 write the report", timings):
        summary = {**environment(), "timings": timings, "tasks": "all 33" if tasks is None else ", ".join(tasks),
                   "data": data, "config": to_dict(cfg),
                   "params": parameter_report(cfg), "train": result, "eval": ev}
        (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
        report = write_report(out, summary)
    print(f"\nAvg. Len on variant D: seer {ev['seer']['avg_len']:.2f}, expert {ev['expert']['avg_len']:.2f}, "
          f"noop {ev['noop']['avg_len']:.2f}; seer on training variant {ev['seer_seen']['variant']}: "
          f"{ev['seer_seen']['avg_len']:.2f}   report: {report}   ({jax.devices()[0].platform})")
    return 0


def register(subparsers, name: str, help_text: str) -> None:
    p = subparsers.add_parser(name, help=help_text, description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="demo_out", help="output directory (default ./demo_out)")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty --out")
    p.add_argument("--variants", default="A,B,C", help="training scene variants")
    p.add_argument("--tasks", default=",".join(DEMO_TASKS),
                   help="tasks of the demonstrations and the evaluation chains (comma-separated, or 'all'; "
                        "default: the 8 drawer, door, switch and button tasks)")
    p.add_argument("--episodes-per-task", type=int, default=8, help="per task and variant")
    p.add_argument("--image-size", type=int, default=64, help="camera images' side in pixels (data, model, eval)")
    p.add_argument("--num-envs", type=int, default=16, help="worlds simulated together (data and eval)")
    p.add_argument("--steps", type=int, default=400, help="training steps")
    p.add_argument("--batch-size", type=int, default=16, help="training batch (samples per optimizer step)")
    p.add_argument("--chains", type=int, default=16, help="evaluation chains on variant D")
    p.add_argument("--max-steps", type=int, default=180, help="control steps per subtask (CALVIN: 360)")
    p.add_argument("--seed", type=int, default=0, help="seed of the data, the evaluation chains and training")
    p.add_argument("overrides", nargs="*", metavar="section.field=value",
                   help="config overrides of the demo's `small` config, e.g. train.lr=3e-4")
    p.set_defaults(func=run)
