"""`seer-jax <command>`: the project's command line.

Each command group lives next to the code it drives and exposes `register(subparsers, name, help)`, which
adds its parser and sets `func` on it. Building the parsers imports no JAX, TensorFlow or MuJoCo: groups
load lazily (only the group named on the command line), and a group whose code needs those imports points
`func` at it with `lazy("module:function")`, so `--help` stays fast and a serving install does not need the
training or simulation extras. A command that builds its config from a preset declares it with
`add_preset_arguments` and reads it with `preset_config`, so presets and overrides mean the same everywhere.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from typing import Sequence

# command -> ("module[:register function]" providing `register`, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "info": ("seer_jax.info", "presets, parameter counts, checkpoint contents"),
    "train": ("seer_jax.train.cli", "pretrain or fine-tune Seer"),
    "eval": ("seer_jax.evaluate.cli", "evaluate a policy (MJX playtable, LIBERO, CALVIN)"),
    "convert": ("seer_jax.convert.cli", "convert PyTorch MAE, CLIP and Seer checkpoints"),
    "data": ("seer_jax.data_cli", "build, convert, inspect and benchmark data sets"),
    "export": ("seer_jax.serve.cli:register_export", "export a self-contained policy artifact"),
    "serve": ("seer_jax.serve.cli", "serve a policy over websockets (openpi protocol)"),
    "bench": ("seer_jax.bench_cli", "measure training, inference and data throughput"),
    "demo": ("seer_jax.demo", "build data, train, evaluate and report on the CPU"),
}


class HelpFormatter(argparse.HelpFormatter):
    """Wraps a description or epilog paragraph by paragraph; a paragraph with indented lines (a list, a
    usage block) is printed as written."""

    def _fill_text(self, text, width, indent):
        paragraphs = re.split(r"\n[ \t]*\n", text.strip("\n"))
        out = []
        for para in paragraphs:
            lines = para.splitlines()
            if any(line[:1].isspace() for line in lines):
                out.append("\n".join(indent + line for line in lines))
            else:
                out.append(super()._fill_text(para, width, indent))
        return "\n\n".join(out)


class Parser(argparse.ArgumentParser):
    """The parser of every command and subcommand (argparse passes its class on to subparsers)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)


def lazy(target: str):
    """'module:function' -> a command `func` that imports the module only when the command runs."""
    module, _, name = target.partition(":")

    def run(args):
        return getattr(importlib.import_module(module), name)(args)

    run.target = target
    return run


def add_preset_arguments(parser: argparse.ArgumentParser, preset_help: str, *, default: str | None = None,
                         required: bool = False, group=None, older: str | None = None,
                         overrides_help: str = "config overrides of the preset, e.g. train.lr=3e-4") -> None:
    """The arguments `preset_config` reads: `--preset NAME` (`older`: a second spelling of the flag; added to
    `group` where given, e.g. one exclusive of --checkpoint) and the positional `overrides`
    (section.field=value ...), which `main` also takes after an option."""
    flags = ("--preset", older) if older else ("--preset",)
    (group or parser).add_argument(*flags, dest="preset", default=default, required=required, metavar="PRESET",
                                   help=preset_help)
    parser.add_argument("overrides", nargs="*", metavar="section.field=value", help=overrides_help)


def preset_config(preset: str, overrides: Sequence[str], command: str):
    """The Config of a preset with `section.field=value` overrides applied, as every command reads them
    (`seer_jax.config.override`); an unknown preset or a bad override stops with one line
    `seer-jax COMMAND: ...`. Imports no JAX."""
    from seer_jax.config import get_preset, override

    try:
        return override(get_preset(preset), list(overrides))
    except KeyError as e:
        raise SystemExit(f"seer-jax {command}: {e.args[0]}") from None
    except ValueError as e:
        raise SystemExit(f"seer-jax {command}: {e}") from None


def refuse_overrides(args: argparse.Namespace, command: str) -> None:
    """Stop where overrides were given to a command that reads its config from elsewhere than --preset."""
    if args.overrides:
        raise SystemExit(f"seer-jax {command}: overrides ({' '.join(args.overrides)}) apply to --preset only")


def _register(sub, name: str, target: str, help_text: str) -> None:
    module, _, function = target.partition(":")
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as e:
        if e.name and (e.name == module or module.startswith(e.name + ".")):
            raise SystemExit(f"seer-jax {name}: not available in this build ({module} is missing)")
        raise SystemExit(f"seer-jax {name}: needs the package '{e.name}'; install seer-jax[all]")
    getattr(mod, function or "register")(sub, name, help_text)


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = Parser(prog="seer-jax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = next((a for a in argv if not a.startswith("-")), None)
    for name, (target, help_text) in COMMANDS.items():
        if name == wanted:
            _register(sub, name, target, help_text)
        else:
            sub.add_parser(name, help=help_text)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args, extra = parser.parse_known_args(argv)
    if extra:  # overrides given after an option (`--out RUN train.lr=3e-4`) belong to the command's overrides
        from seer_jax.config import is_override

        if not isinstance(getattr(args, "overrides", None), list) or not all(map(is_override, extra)):
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        args.overrides += extra
    if not getattr(args, "func", None):
        parser.print_help()
        return 0 if args.command is None else 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
