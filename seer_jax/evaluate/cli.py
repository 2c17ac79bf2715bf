"""`seer-jax eval ...`: evaluate a policy. `eval sim` runs the MJX playtable's chained evaluation.

`eval sim --checkpoint` takes its defaults from the checkpoint: the image size from its `model.image_size`,
the chains' tasks and the training variants from the `build_sim.json` that `seer-jax data build-sim` wrote
beside the data sets named in the checkpoint's data metadata, and the protocol (`eval.variant`, `chains`,
`num_envs`, `max_steps`) from its `eval` section when that names the playtable (`EvalConfig`; otherwise the
playtable's defaults). It evaluates on `eval.variant` (D) and on the first training variant (the one that
shares D's button and switch sides, A, for the usual A,B,C). Explicit flags override every default.
`eval calvin` and `eval libero` take their protocol defaults from the checkpoint's `eval` section the same
way (`seer_jax.evaluate.settings`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from seer_contract.norm_stats import NormStats
from seer_jax.config import EvalConfig
from seer_jax.evaluate.settings import checkpoint_config, eval_settings, settings_line

BUILTIN_IMAGE_SIZE = 128  # built-in policies read no images; this is only the GIFs' size


def _build_record(builder_dir: str) -> tuple[dict | None, Path | None]:
    """The build_sim.json of a build-sim data set (in its builder directory or the two folders above)."""
    d = Path(builder_dir)
    for folder in (d, d.parent, d.parent.parent):
        f = folder / "build_sim.json"
        if f.is_file():
            return json.loads(f.read_text()), f
    return None, None


def training_data(norm_stats: dict | None) -> dict:
    """What a checkpoint's data metadata says about the playtable data it was trained on:
    {"variants": [...] in build order, "tasks": list or None (all 33), "records": [paths], "unknown": why the
    tasks are not known (None when they are)}."""
    out = {"variants": [], "tasks": [], "records": [], "unknown": None}
    datasets = NormStats.from_json(norm_stats).datasets
    if not datasets:
        out["unknown"] = "the checkpoint holds no data metadata"
    for ds in datasets:
        record, path = _build_record(ds.builder_dir) if ds.builder_dir else (None, None)
        if record is None:
            out["unknown"] = f"no build_sim.json beside its data set {ds.builder_dir or ds.name}"
            continue
        out["records"].append(str(path))
        out["variants"] += [v for v in record.get("variants", []) if v not in out["variants"]]
        tasks = record.get("tasks")
        if tasks is None:
            out["unknown"] = f"{path} names no tasks"
        elif tasks == "all":
            out["tasks"] = None
        elif out["tasks"] is not None:
            out["tasks"] += [t for t in tasks if t not in out["tasks"]]
    if out["unknown"]:
        out["tasks"] = None
    return out


def _split(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def sim_settings(args: argparse.Namespace) -> dict:
    """Image size, tasks (None: all 33), variants, chains, num_envs and max_steps of an `eval sim` run, and
    where each came from."""
    cfg = data = None
    if args.checkpoint:
        cfg, norm_stats = checkpoint_config(args.checkpoint, args.export, "eval sim")
        data = training_data(norm_stats)
    protocol, source = eval_settings(args, "eval sim", ("playtable",), EvalConfig(),
                                     {"variant": "--variants", "chains": "--chains", "num_envs": "--num-envs",
                                      "max_steps": "--max-steps"}, cfg)
    if args.image_size is not None:
        image_size, source["image_size"] = args.image_size, "--image-size"
    elif cfg is not None:
        image_size, source["image_size"] = cfg.model.image_size, "the checkpoint's model.image_size"
    else:
        image_size, source["image_size"] = BUILTIN_IMAGE_SIZE, "built-in default (GIFs only)"
    if args.tasks is not None:
        tasks = None if args.tasks == "all" else _split(args.tasks)
        source["tasks"] = "--tasks"
    elif data is not None and not data["unknown"]:
        tasks = data["tasks"]
        source["tasks"] = f"the training data ({', '.join(data['records'])})"
    else:
        tasks = None
        source["tasks"] = f"all 33 ({data['unknown']}; pass --tasks)" if data is not None else "all 33"
    from seer_jax.envs.scene import expand_variants

    spec = protocol.pop("variant")
    try:
        variants = expand_variants(spec)
    except ValueError as e:
        raise SystemExit(f"seer-jax eval sim: variants {spec!r} from {source['variant']}: {e}") from None
    source["variants"] = source.pop("variant")
    if args.variants is None and data is not None and data["variants"]:
        variants.append(data["variants"][0])
        source["variants"] += f" and the first training variant (trained on {','.join(data['variants'])})"
    return {"image_size": image_size, "tasks": tasks, "variants": list(dict.fromkeys(variants)), **protocol,
            "source": source, "trained_on": data["variants"] if data else None}


def _sim(args: argparse.Namespace) -> int:
    from seer_jax.envs.env import get_env
    from seer_jax.envs.experts import ExpertConfig
    from seer_jax.evaluate.chains import evaluate_chains, format_metrics, make_chains
    from seer_jax.envs.render import RendererUnavailable, select_backend
    from seer_jax.evaluate.policies import load_policy, make_policy

    s = sim_settings(args)
    try:
        make_chains(s["chains"], args.seed, tasks=s["tasks"])  # unknown tasks, or too few for a chain: before loading
    except ValueError as e:
        raise SystemExit(f"seer-jax eval sim: {e}")
    shown = {"image_size": s["image_size"], "tasks": s["tasks"] or "all", "variants": ",".join(s["variants"]),
             **{k: s[k] for k in ("chains", "num_envs", "max_steps")}}
    print(settings_line("eval sim", shown, s["source"]), flush=True)
    policy = None
    if args.checkpoint:
        policy = load_policy(args.checkpoint, num_worlds=min(s["num_envs"], s["chains"]), export=args.export)
    try:
        if args.checkpoint:  # a model sees images: a renderer must run here, before anything is built
            select_backend(args.render)
    except RendererUnavailable as e:
        raise SystemExit(f"seer-jax eval sim: {e}") from None
    out = Path(args.out) if args.out else None
    results = {}
    for j, variant in enumerate(s["variants"]):
        env = get_env(variant)
        p = policy or make_policy(args.policy, env, seed=args.seed,
                                  expert=ExpertConfig(speed=args.expert_speed, noise=args.expert_noise))
        where = out if out is None or j == 0 else out / f"variant_{variant}"
        results[variant] = evaluate_chains(p, variant, s["chains"], s["num_envs"], max_steps=s["max_steps"],
                                           seed=args.seed, image_size=s["image_size"], render_backend=args.render,
                                           out_dir=where, num_gifs=args.gifs, env=env, tasks=s["tasks"])
        print(format_metrics(results[variant]), flush=True)
    first, *others = s["variants"]
    combined = {**results[first], "settings": {k: s[k] for k in ("source", "trained_on")},
                "other_variants": {v: results[v] for v in others}}
    path = args.json or (out / "metrics.json" if out else None)
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(combined, indent=2))
    keys = ("avg_len", "avg_len_ci95", "success_at_length", "success_given_previous", "num_chains", "diverged")
    print(json.dumps({v: {**{k: m[k] for k in keys}, "wall_s": round(m["wall_s"], 1)} for v, m in results.items()},
                     indent=2))
    return 0


def register(subparsers, name: str, help_text: str) -> None:
    p = subparsers.add_parser(name, help=help_text, description=help_text)
    sub = p.add_subparsers(dest="eval_command", metavar="SUITE")
    sim = sub.add_parser("sim", help="chained CALVIN-style evaluation on the MJX playtable",
                         description="CALVIN protocol on the playtable: fixed seeded 5-task chains, no reset "
                                     "between subtasks, abort at the first failure; reports Avg. Len, success at "
                                     "each length (and given the previous one), per-task success and what was done "
                                     "when each task was asked. With --checkpoint the image size, the tasks, the "
                                     "variants and the protocol (its eval section, where that names the "
                                     "playtable) default to the checkpoint's.")
    who = sim.add_mutually_exclusive_group(required=True)
    who.add_argument("--checkpoint", help="a Seer training checkpoint directory (or an export, with --export)")
    who.add_argument("--policy", choices=("expert", "noop"), help="a built-in policy instead of a checkpoint")
    sim.add_argument("--export", action="store_true", help="--checkpoint is an export directory")
    sim.add_argument("--variants", "--variant", dest="variants", metavar="V[,V...]",
                     help="scene variants to evaluate on, comma-separated (A-D, random layouts R<seed>, ranges "
                          f"R0-R7); default eval.variant ({EvalConfig().variant}) and, with --checkpoint, also the "
                          "first variant it was trained on")
    sim.add_argument("--chains", type=int, help=f"number of 5-task chains evaluated per variant (default "
                                                f"eval.chains, {EvalConfig().chains})")
    sim.add_argument("--num-envs", type=int, help=f"worlds stepped together (default eval.num_envs, "
                                                  f"{EvalConfig().num_envs})")
    sim.add_argument("--max-steps", type=int, help=f"control steps allowed per subtask (default eval.max_steps, "
                                                   f"{EvalConfig().max_steps})")
    sim.add_argument("--image-size", type=int,
                     help=f"camera images' side in pixels; default the checkpoint's model.image_size "
                          f"({BUILTIN_IMAGE_SIZE} for --policy, whose images are only the GIFs')")
    sim.add_argument("--render", default="auto", choices=("auto", "warp", "mujoco"), help="render backend")
    sim.add_argument("--seed", type=int, default=0, help="chain list and reset seed")
    sim.add_argument("--tasks", help="draw the chains from these tasks only (comma-separated, or 'all'); default "
                                     "the tasks of the checkpoint's training data, else all 33")
    sim.add_argument("--expert-speed", type=float, default=1.0, help="--policy expert: speed factor (1 = nominal)")
    sim.add_argument("--expert-noise", type=float, default=0.0, help="--policy expert: std of its action noise")
    sim.add_argument("--json", help="write the metrics here (default: OUT/metrics.json when --out is given); the "
                                    "first variant's at the top, the others under other_variants")
    sim.add_argument("--out", help="directory for metrics.json, chains.png, asked_vs_done.png and GIFs (the "
                                   "variants after the first in OUT/variant_V)")
    sim.add_argument("--gifs", type=int, default=3, help="GIFs of the first chains (needs --out)")
    sim.set_defaults(func=_sim)
    from seer_jax.evaluate.calvin import add_parser as add_calvin
    from seer_jax.evaluate.libero import add_parser as add_libero

    from seer_jax.evaluate.language import add_parser as add_language

    add_calvin(sub)
    add_libero(sub)
    add_language(sub)
    p.set_defaults(func=lambda a: p.print_help() or 2)
