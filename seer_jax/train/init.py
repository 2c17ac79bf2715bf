"""Initialise a run's parameters from another checkpoint (fine-tune from pretraining, or start from a
converted MAE + CLIP checkpoint), reporting every key that was not simply copied.

Rules, per parameter path of the new model:
  * in the checkpoint with the same shape: copied;
  * `inv_tokens` with `train.reset_action_token`, `frs_tokens` with `train.reset_obs_token`: kept at their
    fresh initialisation (zeros), as the reference drops those keys;
  * `timestep_embedding` (1, K_old, 1, D) with K_old > K: its first K rows (14 -> 10, 11 -> 7);
  * missing from the checkpoint: kept at the fresh initialisation and listed as missing; a missing frozen
    encoder (one of `vision_encoder`, `text_encoder` not in `train.train_encoders`) is an error, since it
    would never be trained;
  * any other shape difference: an error.
Checkpoint paths the new model does not have are listed as unexpected. Nothing is skipped silently: the
report goes to the log and to `init_report.json` beside the run.

`random_frozen_encoders` is the rule that no encoder trains frozen at random init unless the config says so.
"""

from __future__ import annotations

import jax
import numpy as np
from flax import traverse_util

from seer_jax.config import Config, TrainConfig

TIMESTEP_EMBEDDING = ("timestep_embedding",)


class InitError(ValueError):
    pass


def _name(path: tuple) -> str:
    return "/".join(str(p) for p in path)


def reset_paths(tcfg: TrainConfig) -> set[tuple]:
    paths = set()
    if tcfg.reset_action_token:
        paths.add(("inv_tokens",))
    if tcfg.reset_obs_token:
        paths.add(("frs_tokens",))
    return paths


def init_from(fresh: dict, loaded: dict, tcfg: TrainConfig, source: str = "checkpoint") -> tuple[dict, dict]:
    """(params, report): `fresh` (the new model's initialisation) updated from `loaded` by the rules above."""
    new = traverse_util.flatten_dict(fresh)
    old = traverse_util.flatten_dict(loaded)
    resets = reset_paths(tcfg)
    report = {"source": source, "copied": 0, "reset": [], "sliced": {}, "missing": [], "unexpected": []}
    out = {}
    for path, value in new.items():
        name = _name(path)
        if path in resets:
            out[path] = value
            report["reset"].append(name)
            continue
        if path not in old:
            if path[0] in tcfg.frozen_encoders:
                raise InitError(f"{source} has no {name}: the frozen encoder would stay at its random "
                                f"initialisation (convert the MAE/CLIP weights into the checkpoint first)")
            out[path] = value
            report["missing"].append(name)
            continue
        have, want = tuple(np.shape(old[path])), tuple(np.shape(value))
        if have == want:
            out[path] = jax.numpy.asarray(old[path], dtype=value.dtype)
            report["copied"] += 1
        elif path == TIMESTEP_EMBEDDING and len(have) == 4 and have[0] == want[0] and have[2:] == want[2:] \
                and have[1] > want[1]:
            out[path] = jax.numpy.asarray(old[path][:, :want[1]], dtype=value.dtype)
            report["sliced"][name] = [list(have), list(want)]
        else:
            raise InitError(f"{source}: {name} has shape {have}, the model expects {want}")
    report["unexpected"] = sorted(_name(p) for p in old if p not in new)
    missing_resets = [_name(p) for p in resets if p not in new]
    if missing_resets:
        raise InitError(f"cannot reset {missing_resets}: the model has no such parameter")
    return traverse_util.unflatten_dict(out), report


def random_frozen_encoders(cfg: Config, source: Config | None = None) -> list[str]:
    """The encoders `cfg` would hold frozen at random weights: all its frozen encoders without `init_from`,
    or those the `init_from` checkpoint's run (its config `source`) itself held frozen at random."""
    frozen = cfg.train.frozen_encoders
    if source is None:
        return list(frozen)
    if not source.train.allow_random_frozen:
        return []
    return [e for e in frozen if e in source.train.frozen_encoders]


def check_encoder_weights(cfg: Config, source: Config | None = None) -> None:
    """Refuse, in one line, to train with a frozen encoder at random init unless `train.allow_random_frozen`."""
    random = random_frozen_encoders(cfg, source)
    if random and not cfg.train.allow_random_frozen:
        where = "its random initialisation" if source is None else f"the random weights of {cfg.train.init_from}"
        raise InitError(f"{', '.join(random)} would train frozen at {where}: load weights with train.init_from "
                        f"(converted MAE/CLIP or a run of ours), train it with train.train_encoders="
                        f"{','.join(random)}, or allow it with train.allow_random_frozen=true")


def format_report(report: dict) -> str:
    lines = [f"init from {report['source']}: {report['copied']} arrays copied"]
    if report["reset"]:
        lines.append(f"  reset to fresh init: {', '.join(report['reset'])}")
    for name, (a, b) in report["sliced"].items():
        lines.append(f"  sliced {name}: {tuple(a)} -> {tuple(b)}")
    if report["missing"]:
        lines.append(f"  MISSING from the checkpoint (kept at fresh init): {', '.join(report['missing'])}")
    if report["unexpected"]:
        lines.append(f"  UNEXPECTED in the checkpoint (not used): {', '.join(report['unexpected'])}")
    return "\n".join(lines)
