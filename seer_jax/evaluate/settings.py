"""Where an eval run's settings come from: the flags, else the checkpoint's `eval` section, else the
suite's defaults (`eval_settings`), and the one line that says so (`settings_line`). Shared by `eval sim`,
`eval calvin` and `eval libero`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Mapping, Sequence

from seer_jax.config import EvalConfig


def checkpoint_config(path: str, export: bool, command: str):
    """(config, norm_stats) of a training checkpoint or an export directory, reading no parameters; a path
    that is neither stops with one line `seer-jax COMMAND: ...`."""
    if export:
        from seer_jax.config import from_dict

        d = Path(path)
        try:
            return (from_dict(json.loads((d / "config.json").read_text())),
                    json.loads((d / "norm_stats.json").read_text()))
        except FileNotFoundError as e:
            raise SystemExit(f"seer-jax {command}: {path} is not an export directory ({e.filename} is missing)")
    from seer_jax.checkpoint import CheckpointError, CheckpointManager, resolve

    try:
        root, step = resolve(path)
        with CheckpointManager(root, read_only=True) as manager:
            got = manager.restore(manager._step(step), load_params=False)
    except CheckpointError as e:
        raise SystemExit(f"seer-jax {command}: {e}")
    return got["config"], got["norm_stats"]


def eval_settings(args: argparse.Namespace, command: str, suites: Sequence[str], protocol: EvalConfig,
                  flags: Mapping[str, str], cfg=None) -> tuple[dict, dict]:
    """({field: value}, {field: where it came from}) of an eval run's protocol fields, `flags` mapping each
    EvalConfig field to its flag (default None): the flag where given; else the `eval` section of the
    checkpoint's config (`cfg`, read from `args.checkpoint` when not passed) where its suite is one of
    `suites`; else `protocol`, the suite's defaults."""
    given = {f: getattr(args, flag[2:].replace("-", "_")) for f, flag in flags.items()}
    if cfg is None and args.checkpoint and None in given.values():
        cfg = checkpoint_config(args.checkpoint, args.export, command)[0]
    own = cfg is not None and cfg.eval.suite in suites
    fallback = "the default" if cfg is None else f"the default (the checkpoint's eval.suite is {cfg.eval.suite!r})"
    values, source = {}, {}
    for f, flag in flags.items():
        if given[f] is not None:
            values[f], source[f] = given[f], flag
        else:
            values[f] = getattr(cfg.eval if own else protocol, f)
            source[f] = f"the checkpoint's eval.{f}" if own else fallback
    return values, source


def settings_line(command: str, values: dict, source: dict) -> str:
    """One line saying each setting of a run and where it came from."""
    return f"{command}: " + "; ".join(f"{k} {v!r} from {source[k]}" for k, v in values.items())
