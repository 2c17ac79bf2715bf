"""`seer-jax export --checkpoint CKPT --out DIR` and `seer-jax serve --export DIR --port 8000`: write a policy
artifact, and serve one over websockets. The parsers only: the work lives in `seer_jax.export.cli` and
`seer_jax.serve.server` (JAX), imported when a command runs.
"""

from __future__ import annotations

import argparse
import logging
import os

from seer_jax.cli import add_preset_arguments


def _exists(path: str | None, what: str, command: str) -> None:
    """Stop in one line, before JAX loads, when a directory given on the command line is not there."""
    if path is not None and not os.path.exists(os.path.expanduser(path)):
        raise SystemExit(f"seer-jax {command}: {what} {os.path.abspath(os.path.expanduser(path))} does not exist")


def export(args: argparse.Namespace) -> int:
    _exists(args.checkpoint, "checkpoint directory", "export")
    from seer_jax.export.cli import run as run_export

    return run_export(args)


def run(args: argparse.Namespace) -> int:
    _exists(args.export, "export directory", "serve")
    from seer_jax.export.format import ExportError
    from seer_jax.export.reader import load_export
    from seer_jax.serve.server import PolicyServer

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        export = load_export(args.export)
    except (ExportError, OSError) as e:
        raise SystemExit(f"seer-jax serve: {e}")
    m = export.manifest
    extra = {"config_name": m["config_name"], "source": m["source"], "versions": m["versions"],
             "param_dtype": m["param_dtype"], "dataset_spec": export.dataset_spec}
    limit = int(args.max_message_mb * (1 << 20)) if args.max_message_mb else None
    server = PolicyServer(lambda: export.policy(1), args.host, args.port, max_message_bytes=limit,
                          extra_metadata=extra)
    print(f"serving {m['config_name']} from {export.directory} on ws://{args.host}:{args.port} "
          f"(GET /healthz; Ctrl-C stops)", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    return 0


def register(subparsers, name: str, help_text: str) -> None:
    p = subparsers.add_parser(name, help=help_text, description=help_text)
    p.add_argument("--export", required=True, help="an export directory (seer-jax export)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000; 0 picks a free one)")
    p.add_argument("--max-message-mb", type=float,
                   help="largest observation message accepted (default: twice the two camera images + 1 MiB)")
    p.set_defaults(func=run)


EXPORT = """\
A self-contained policy artifact that runs with jax and numpy only (its layout: docs/serving.md).

  seer-jax export --checkpoint CKPT [--step N] --out DIR [--bf16] [--batch-size N] [--instructions FILE]
  seer-jax export --preset NAME [section.field=value ...] --random-init [--seed S] --out DIR [...]"""


def register_export(subparsers, name: str, help_text: str) -> None:
    p = subparsers.add_parser(name, help=help_text, description=EXPORT)
    p.add_argument("--checkpoint", help="a seer-jax checkpoint (root, run directory or step directory)")
    p.add_argument("--step", type=int, help="checkpoint step (default: the latest)")
    add_preset_arguments(p, "a preset name, with --random-init",
                         overrides_help="with --preset: config overrides, e.g. model.seq_len=7")
    p.add_argument("--random-init", action="store_true", help="untrained weights (for testing a robot setup)")
    p.add_argument("--seed", type=int, default=0, help="seed of --random-init")
    p.add_argument("--out", required=True, help="output directory (absent or empty)")
    p.add_argument("--bf16", action="store_true", help="store and run the parameters in bfloat16")
    p.add_argument("--batch-size", type=int, action="append", default=[],
                   help="also export the step for this many worlds (repeatable); B=1 is always exported")
    p.add_argument("--camera-size", type=int, nargs="+", metavar="PX",
                   help="camera H W (both views) or H W H' W' (static, gripper); default the model's image size")
    p.add_argument("--instructions", help="a text file, one instruction a line, to precompute CLIP features for")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--temporal-ensembling", dest="temporal_ensembling", action="store_true", default=None,
                      help="execute exponentially ensembled chunks (LIBERO / real robot)")
    mode.add_argument("--first-action", dest="temporal_ensembling", action="store_false",
                      help="execute the first action of each chunk (CALVIN)")
    p.add_argument("--ensembling-temp", type=float, help="k of the weights exp(-k i) (default: the config's)")
    p.add_argument("--dataset", help="the dataset whose action normaliser de-normalises (stats of a mixture)")
    p.add_argument("--platforms", help="comma-separated lowering platforms, e.g. cpu,cuda (default: this backend)")
    p.set_defaults(func=export)
