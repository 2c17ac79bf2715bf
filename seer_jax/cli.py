"""`seer-jax <command>`: the project's command line.

Each command group lives next to the code it drives and exposes `register(subparsers)`, which adds its
parser and sets `func` on it. Groups are imported lazily so `seer-jax --help` stays fast and a serving
install does not need the training or simulation extras.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# command -> (module providing `register`, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "info": ("seer_jax.info", "presets, parameter counts, checkpoint contents"),
    "train": ("seer_jax.train.cli", "pretrain or fine-tune Seer"),
    "eval": ("seer_jax.evaluate.cli", "evaluate a policy (MJX playtable, LIBERO, CALVIN)"),
    "convert": ("seer_jax.convert.cli", "convert PyTorch MAE, CLIP and Seer checkpoints"),
    "data": ("data_pipelines.cli", "build, convert, inspect and benchmark data sets"),
    "export": ("seer_jax.export", "export a self-contained policy artifact"),
    "serve": ("seer_jax.serve.cli", "serve a policy over websockets (openpi protocol)"),
    "bench": ("seer_jax.bench", "measure training, inference and data throughput"),
    "demo": ("seer_jax.demo", "build data, train, evaluate and report on the CPU"),
}


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="seer-jax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = next((a for a in argv if not a.startswith("-")), None)
    for name, (module, help_text) in COMMANDS.items():
        if name != wanted:
            sub.add_parser(name, help=help_text)
            continue
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as e:
            if e.name and (e.name == module or module.startswith(e.name + ".")):
                raise SystemExit(f"seer-jax {name}: not available in this build ({module} is missing)")
            raise SystemExit(f"seer-jax {name}: needs the package '{e.name}'; install seer-jax[all]")
        mod.register(sub, name, help_text)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0 if args.command is None else 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
