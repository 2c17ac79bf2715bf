"""`seer-jax train --config PRESET [section.field=value ...] --data DIR... --out DIR [--resume]`."""

from __future__ import annotations

import argparse
import dataclasses
import importlib


def _hook(spec: str):
    """'package.module:function' -> the function (imported only when asked for)."""
    module, sep, name = spec.partition(":")
    if not sep or not module or not name:
        raise SystemExit(f"seer-jax train: --eval-hook must look like package.module:function, got {spec!r}")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as e:
        raise SystemExit(f"seer-jax train: cannot load --eval-hook {spec!r}: {e}")


def run(args: argparse.Namespace) -> int:
    from seer_jax import parallel

    parallel.initialize_distributed(args.distributed)  # before anything touches a device

    import jax

    from seer_jax.config import get_preset, override

    if args.compilation_cache:
        jax.config.update("jax_compilation_cache_dir", args.compilation_cache)
    try:
        cfg = override(get_preset(args.config), args.overrides)
    except (KeyError, ValueError) as e:
        raise SystemExit(f"seer-jax train: {e.args[0] if isinstance(e, KeyError) else e}")
    if args.data:
        cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, datasets=tuple(args.data)))
    from seer_jax.train.loop import TrainError, train

    try:
        result = train(cfg, args.out, resume=args.resume, stop_at=args.stop_at,
                       eval_hook=_hook(args.eval_hook) if args.eval_hook else None,
                       sim_eval_every=args.sim_eval_every, eval_batches=args.eval_batches,
                       train_split=args.train_split, val_split=args.val_split,
                       progress=not args.no_progress, tensorboard=not args.no_tensorboard)
    except TrainError as e:
        raise SystemExit(f"seer-jax train: {e}")
    if jax.process_index() == 0:
        print(f"finished at step {result['step']}; checkpoints in {args.out}/checkpoints")
    return 0


def register(subparsers, name: str, help_text: str) -> None:
    p = subparsers.add_parser(name, help=help_text, description=__doc__.splitlines()[0])
    p.add_argument("--config", required=True, help="a preset name (seer-jax info --list-presets)")
    p.add_argument("overrides", nargs="*", metavar="section.field=value", help="config overrides, e.g. train.lr=3e-4")
    p.add_argument("--data", nargs="+", metavar="DIR", help="data set directories or builder names "
                   "(sets data.datasets); 'synthetic' for an in-memory stand-in")
    p.add_argument("--out", required=True, help="run directory (config, checkpoints, metrics, TensorBoard)")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out")
    p.add_argument("--stop-at", type=int, help="stop after this optimizer step (default: train.total_steps)")
    p.add_argument("--eval-hook", metavar="MODULE:FUNCTION",
                   help="a callable (params, config, step) -> {metric: value}, e.g. a batched sim rollout")
    p.add_argument("--sim-eval-every", type=int, help="steps between --eval-hook calls (default train.eval_every)")
    p.add_argument("--train-split", default="train", help="TFDS split to train on (slices allowed: train[:95%%])")
    p.add_argument("--val-split", default="val", help="TFDS split for the validation loss (train.eval_every > 0)")
    p.add_argument("--eval-batches", type=int, default=4, help="validation batches per evaluation")
    p.add_argument("--distributed", choices=("auto", "on", "off"), default="auto",
                   help="jax.distributed.initialize(): auto = when launched multi-process (SLURM, MPI, TPU pod, "
                        "JAX_COORDINATOR_ADDRESS)")
    p.add_argument("--compilation-cache", metavar="DIR", help="persistent XLA compilation cache directory")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-tensorboard", action="store_true", help="no TensorBoard event files")
    p.set_defaults(func=run)
