"""`seer-jax info`: list presets, count parameters per module, describe a checkpoint."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from seer_jax.cli import add_preset_arguments, preset_config, refuse_overrides
from seer_jax.config import PRESETS, to_dict


def parameter_report(cfg) -> dict:
    """{"trainable": N, "frozen": N, "modules": {name: {"params": N, "trainable": bool}}} of a Config, without
    allocating; frozen are the encoders its `train.train_encoders` leaves out."""
    from seer_jax.model.seer import count_params, param_shapes

    shapes = param_shapes(cfg.model)
    frozen = cfg.train.frozen_encoders
    modules = {k: {"params": count_params(v), "trainable": k not in frozen} for k, v in sorted(shapes.items())}
    return {
        "trainable": sum(m["params"] for m in modules.values() if m["trainable"]),
        "frozen": sum(m["params"] for m in modules.values() if not m["trainable"]),
        "modules": modules,
    }


def _print_report(name: str, report: dict) -> None:
    print(f"preset {name}")
    width = max(len(k) for k in report["modules"])
    for k, m in report["modules"].items():
        print(f"  {k:<{width}}  {m['params']:>13,}  {'trainable' if m['trainable'] else 'frozen'}")
    print(f"  {'trainable':<{width}}  {report['trainable']:>13,}  ({report['trainable'] / 1e6:.2f} M)")
    print(f"  {'frozen':<{width}}  {report['frozen']:>13,}  ({report['frozen'] / 1e6:.2f} M)")


def _checkpoint(args: argparse.Namespace) -> int:
    """What a checkpoint holds (no arrays read) and, with --config, the config stored in it."""
    path = Path(args.checkpoint).expanduser().absolute()
    if not path.exists():  # before JAX and Orbax load
        raise SystemExit(f"seer-jax info: checkpoint directory {path} does not exist")
    from seer_jax.checkpoint import CheckpointError, CheckpointManager, describe_checkpoint

    try:
        info = describe_checkpoint(path)
        if args.config:
            with CheckpointManager(info["directory"], read_only=True) as manager:
                config = to_dict(manager.restore(info["step"], load_params=False)["config"])
    except CheckpointError as e:
        raise SystemExit(f"seer-jax info: {e}") from None
    if args.json:
        print(json.dumps({**info, "config": config} if args.config else info, indent=2))
        return 0
    print("\n".join(f"{k}: {v}" for k, v in info.items()))
    if args.config:
        print(json.dumps(config, indent=2))
    return 0


def run(args: argparse.Namespace) -> int:
    if args.list_presets or args.checkpoint:
        refuse_overrides(args, "info")
    if args.list_presets:
        for name, cfg in PRESETS.items():
            m, t = cfg.model, cfg.train
            print(f"{name:<22} D={m.hidden_dim:<5} layers={m.num_layers:<3} Q={m.num_resampler_query:<3} "
                  f"No={m.num_obs_token_per_image:<3} K={m.seq_len:<3} img={m.image_size:<4} phase={t.phase:<9} "
                  f"lr={t.lr:g} batch={t.batch_size}")
        return 0
    if args.checkpoint:
        return _checkpoint(args)
    if not args.preset:
        raise SystemExit("seer-jax info: give --preset NAME, --checkpoint DIR or --list-presets")
    cfg = preset_config(args.preset, args.overrides, "info")
    report = parameter_report(cfg)
    if args.json:
        print(json.dumps(report if not args.config else {**report, "config": to_dict(cfg)}, indent=2))
    else:
        _print_report(args.preset, report)
        if args.config:
            print(json.dumps(to_dict(cfg), indent=2))
    return 0


def register(subparsers, name: str, help_text: str) -> None:
    p = subparsers.add_parser(name, help=help_text, description=help_text)
    add_preset_arguments(p, "a preset name (see --list-presets)",
                         overrides_help="with --preset: config overrides, e.g. model.hidden_dim=512")
    p.add_argument("--checkpoint", help="a seer-jax checkpoint: its root, a run directory or one step's directory")
    p.add_argument("--list-presets", action="store_true", help="list the named presets")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--config", action="store_true",
                   help="also print the full config: the preset's, or the one stored in --checkpoint")
    p.set_defaults(func=run)
