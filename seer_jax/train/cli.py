"""`seer-jax train --preset PRESET [section.field=value ...] --data DIR... --out DIR [--resume]`.

Before JAX or TensorFlow is imported, the command checks what it can: the preset and the overrides, the
config (`seer_jax.train.checks`), --stop-at, and every data set entry, which becomes an absolute builder
directory (`data_pipelines.paths`; a build-sim --out folder holding one data set stands for it). Each
problem stops it with one line.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import os

EPILOG = """\
To train a run longer, resume it with a larger total:

  seer-jax train --preset P ... --out RUN --resume train.total_steps=40000

The steps after the checkpoint then follow the warmup-cosine schedule over the new total (the LR at the
resumed step rises from the old curve to the new one); docs/training.md, 'Training longer'."""


def _hook(spec: str):
    """'package.module:function' -> the function (imported only when asked for)."""
    module, sep, name = spec.partition(":")
    if not sep or not module or not name:
        raise SystemExit(f"seer-jax train: --eval-hook must look like package.module:function, got {spec!r}")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as e:
        raise SystemExit(f"seer-jax train: cannot load --eval-hook {spec!r}: {e}")


def split_data_args(tokens: list[str], command: str) -> tuple[list[str], list[str]]:
    """--data's tokens -> (data set entries, overrides): `--data DIR train.lr=3e-4` takes the override too."""
    from seer_jax.config import is_override

    data, overrides = [], []
    for tok in tokens:
        if is_override(tok):
            overrides.append(tok)
        elif "=" in tok and not os.path.exists(tok.partition("@")[0]):
            raise SystemExit(f"seer-jax {command}: --data {tok!r} is neither a data set nor an override "
                             f"section.field=value of a config section (model, data, train, eval)")
        else:
            data.append(tok)
    return data, overrides


def absolute_paths(cfg, command: str):
    """`cfg` with its local data sets (and spec files), data_dir, features_dir and init_from made absolute; a data
    set or spec file that is not there, or a bad spec, stops with one line (a remote path is checked when read)."""
    from data_pipelines.paths import is_remote
    from data_pipelines.standardize import SpecError, checked_entry

    def local(path):
        return path if path is None or is_remote(path) else os.path.abspath(os.path.expanduser(path))

    d = cfg.data
    data_dir = local(d.data_dir)
    datasets = d.datasets
    if tuple(datasets) != ("synthetic",):
        try:
            datasets = tuple(checked_entry(e, data_dir) for e in datasets)
        except (FileNotFoundError, KeyError, SpecError) as e:
            raise SystemExit(f"seer-jax {command}: {e.args[0] if isinstance(e, KeyError) else e}") from None
    data = dataclasses.replace(d, datasets=datasets, data_dir=data_dir, features_dir=local(d.features_dir))
    train = dataclasses.replace(cfg.train, init_from=local(cfg.train.init_from))
    return dataclasses.replace(cfg, data=data, train=train)


def config_from_args(args, command: str):
    """The preset, its overrides and --data as one Config with absolute paths (no JAX imported)."""
    from seer_jax.cli import preset_config

    data, more = split_data_args(args.data or [], command)
    cfg = preset_config(args.preset, list(args.overrides) + more, command)
    if data:
        cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, datasets=tuple(data), mixture=None))
    return absolute_paths(cfg, command)


def run(args: argparse.Namespace) -> int:
    from seer_jax.train.checks import config_problems, data_problem, stop_problem

    cfg = config_from_args(args, "train")
    problems = config_problems(cfg)
    problems += [p for p in (data_problem(cfg), stop_problem(cfg.train.total_steps, args.stop_at)) if p]
    if problems:
        raise SystemExit("seer-jax train: the config cannot train: " + "; ".join(problems))

    from seer_jax import parallel

    parallel.initialize_distributed(args.distributed)  # before anything touches a device

    import jax

    if args.compilation_cache:
        jax.config.update("jax_compilation_cache_dir", os.path.abspath(args.compilation_cache))
    from data_pipelines.errors import DataError
    from seer_jax.train.loop import TrainError, train

    try:
        result = train(cfg, os.path.abspath(args.out), resume=args.resume, stop_at=args.stop_at,
                       eval_hook=_hook(args.eval_hook) if args.eval_hook else None,
                       sim_eval_every=args.sim_eval_every, eval_batches=args.eval_batches,
                       train_split=args.train_split, val_split=args.val_split,
                       progress=not args.no_progress, tensorboard=not args.no_tensorboard)
    except (TrainError, DataError) as e:
        raise SystemExit(f"seer-jax train: {e}") from None
    if jax.process_index() == 0:
        print(f"finished at step {result['step']}; checkpoints in {args.out}/checkpoints")
    return 0


def register(subparsers, name: str, help_text: str) -> None:
    from seer_jax.cli import add_preset_arguments

    p = subparsers.add_parser(name, help=help_text, description=__doc__.split("\n\n")[0], epilog=EPILOG)
    add_preset_arguments(p, "a preset name (seer-jax info --list-presets); --config is the older spelling",
                         required=True, older="--config",
                         overrides_help="config overrides, e.g. train.lr=3e-4 (also accepted after --data)")
    p.add_argument("--data", nargs="+", metavar="DIR", help="data sets (sets data.datasets): builder or dataset "
                   "directories, a build-sim --out folder holding one, or names under data.data_dir; "
                   "'synthetic' for an in-memory stand-in")
    p.add_argument("--out", required=True, help="run directory (config, checkpoints, metrics, TensorBoard)")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out (a larger "
                   "train.total_steps trains it longer)")
    p.add_argument("--stop-at", type=int, metavar="STEP",
                   help="stop after this optimizer step, at most train.total_steps (default: train.total_steps)")
    p.add_argument("--eval-hook", metavar="MODULE:FUNCTION",
                   help="a callable (params, config, step) -> {metric: value}, e.g. a batched sim rollout")
    p.add_argument("--sim-eval-every", type=int, metavar="STEPS",
                   help="steps between --eval-hook calls (default train.eval_every)")
    p.add_argument("--train-split", default="train", help="TFDS split to train on (slices allowed: train[:95%%])")
    p.add_argument("--val-split", help="TFDS split for the validation loss (train.eval_every > 0; default 'val', "
                   "or a held-out slice of train where a data set has no 'val')")
    p.add_argument("--eval-batches", type=int, default=4, help="validation batches per evaluation")
    p.add_argument("--distributed", choices=("auto", "on", "off"), default="auto",
                   help="jax.distributed.initialize(): auto = when launched multi-process (SLURM, MPI, TPU pod, "
                        "JAX_COORDINATOR_ADDRESS)")
    p.add_argument("--compilation-cache", metavar="DIR", help="persistent XLA compilation cache directory")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-tensorboard", action="store_true", help="no TensorBoard event files")
    p.set_defaults(func=run)
