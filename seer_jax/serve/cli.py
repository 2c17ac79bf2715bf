"""`seer-jax serve --export DIR --host 127.0.0.1 --port 8000`: serve an export over websockets."""

from __future__ import annotations

import argparse
import logging


def run(args: argparse.Namespace) -> int:
    from seer_jax.serve.runtime import ExportError, load_export
    from seer_jax.serve.server import PolicyServer

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        export = load_export(args.export)
    except (ExportError, OSError) as e:
        raise SystemExit(f"seer-jax serve: {e}")
    m = export.manifest
    extra = {"config_name": m["config_name"], "source": m["source"], "versions": m["versions"],
             "param_dtype": m["param_dtype"]}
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
