"""`seer-jax eval ...`: evaluate a policy. `eval sim` runs the MJX playtable's chained evaluation."""

from __future__ import annotations

import argparse
import json


def _sim(args: argparse.Namespace) -> int:
    from seer_jax.envs.env import get_env
    from seer_jax.envs.experts import ExpertConfig
    from seer_jax.evaluate.chains import evaluate_chains, make_chains
    from seer_jax.evaluate.policies import load_policy, make_policy

    tasks = args.tasks.split(",") if args.tasks else None
    try:
        make_chains(args.chains, args.seed, tasks=tasks)  # unknown tasks, or too few for a chain: before loading
    except ValueError as e:
        raise SystemExit(f"seer-jax eval sim: {e}")
    env = get_env(args.variant)
    if args.checkpoint:
        policy = load_policy(args.checkpoint, num_worlds=min(args.num_envs, args.chains), export=args.export)
    else:
        policy = make_policy(args.policy, env, seed=args.seed,
                             expert=ExpertConfig(speed=args.expert_speed, noise=args.expert_noise))
    m = evaluate_chains(policy, args.variant, args.chains, args.num_envs, max_steps=args.max_steps, seed=args.seed,
                        image_size=args.image_size, render_backend=args.render, out_dir=args.out,
                        num_gifs=args.gifs, json_path=args.json, env=env,
                        tasks=tasks)
    lo, hi = m["avg_len_ci95"]
    print(json.dumps({"avg_len": m["avg_len"], "avg_len_ci95": [lo, hi], "success_at_length": m["success_at_length"],
                      "num_chains": m["num_chains"], "diverged": m["diverged"], "wall_s": round(m["wall_s"], 1)},
                     indent=2))
    return 0


def register(subparsers, name: str, help_text: str) -> None:
    p = subparsers.add_parser(name, help=help_text, description=help_text)
    sub = p.add_subparsers(dest="eval_command", metavar="SUITE")
    sim = sub.add_parser("sim", help="chained CALVIN-style evaluation on the MJX playtable",
                         description="CALVIN protocol on the playtable: fixed seeded 5-task chains, no reset "
                                     "between subtasks, abort at the first failure; reports Avg. Len.")
    who = sim.add_mutually_exclusive_group(required=True)
    who.add_argument("--checkpoint", help="a Seer training checkpoint directory (or an export, with --export)")
    who.add_argument("--policy", choices=("expert", "noop"), help="a built-in policy instead of a checkpoint")
    sim.add_argument("--export", action="store_true", help="--checkpoint is an export directory")
    sim.add_argument("--variant", default="D", choices=("A", "B", "C", "D"))
    sim.add_argument("--chains", type=int, default=1000)
    sim.add_argument("--num-envs", type=int, default=256, help="worlds stepped together")
    sim.add_argument("--max-steps", type=int, default=360, help="control steps allowed per subtask")
    sim.add_argument("--image-size", type=int, default=224)
    sim.add_argument("--render", default="auto", choices=("auto", "warp", "mujoco"), help="render backend")
    sim.add_argument("--seed", type=int, default=0, help="chain list and reset seed")
    sim.add_argument("--tasks", help="draw the chains from these tasks only (comma-separated; default all 33)")
    sim.add_argument("--expert-speed", type=float, default=1.0)
    sim.add_argument("--expert-noise", type=float, default=0.0)
    sim.add_argument("--json", help="write the metrics here (default: OUT/metrics.json when --out is given)")
    sim.add_argument("--out", help="directory for metrics.json, chains.png and GIFs")
    sim.add_argument("--gifs", type=int, default=3, help="GIFs of the first chains (needs --out)")
    sim.set_defaults(func=_sim)
    from seer_jax.evaluate.calvin import add_parser as add_calvin
    from seer_jax.evaluate.libero import add_parser as add_libero

    add_calvin(sub)
    add_libero(sub)
    p.set_defaults(func=lambda a: p.print_help() or 2)
