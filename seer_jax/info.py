"""`seer-jax info`: list presets, count parameters per module, describe a checkpoint."""

from __future__ import annotations

import argparse
import json

from seer_jax.config import PRESETS, get_preset, to_dict


def parameter_report(model_cfg) -> dict:
    """{"trainable": N, "frozen": N, "modules": {name: {"params": N, "trainable": bool}}} without allocating."""
    from seer_jax.model.seer import FROZEN_MODULES, count_params, param_shapes

    shapes = param_shapes(model_cfg)
    modules = {k: {"params": count_params(v), "trainable": k not in FROZEN_MODULES} for k, v in sorted(shapes.items())}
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


def run(args: argparse.Namespace) -> int:
    if args.list_presets:
        for name, cfg in PRESETS.items():
            m, t = cfg.model, cfg.train
            print(f"{name:<22} D={m.hidden_dim:<5} layers={m.num_layers:<3} Q={m.num_resampler_query:<3} "
                  f"No={m.num_obs_token_per_image:<3} K={m.seq_len:<3} img={m.image_size:<4} phase={t.phase:<9} "
                  f"lr={t.lr:g} batch={t.batch_size}")
        return 0
    if args.checkpoint:
        from seer_jax.train.checkpoint import describe_checkpoint

        info = describe_checkpoint(args.checkpoint)
        print(json.dumps(info, indent=2) if args.json else "\n".join(f"{k}: {v}" for k, v in info.items()))
        return 0
    if not args.preset:
        raise SystemExit("seer-jax info: give --preset NAME, --checkpoint DIR or --list-presets")
    try:
        cfg = get_preset(args.preset)
    except KeyError as e:
        raise SystemExit(f"seer-jax info: {e.args[0]}")
    report = parameter_report(cfg.model)
    if args.json:
        print(json.dumps(report if not args.config else {**report, "config": to_dict(cfg)}, indent=2))
    else:
        _print_report(args.preset, report)
        if args.config:
            print(json.dumps(to_dict(cfg), indent=2))
    return 0


def register(subparsers, name: str, help_text: str) -> None:
    p = subparsers.add_parser(name, help=help_text, description=help_text)
    p.add_argument("--preset", help="a preset name (see --list-presets)")
    p.add_argument("--checkpoint", help="a seer-jax checkpoint directory")
    p.add_argument("--list-presets", action="store_true", help="list the named presets")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--config", action="store_true", help="also print the preset's full config")
    p.set_defaults(func=run)
