"""What a component conversion returns, and the model's expected parameter shapes to convert into."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, Sequence

from seer_jax.config import ModelConfig
from seer_jax.convert.weights import ConversionError, Report


@dataclass
class Converted:
    """One converted module: its params, the `ModelConfig` fields the source implies, and the report."""

    params: dict
    fields: dict[str, Any]
    report: Report
    extras: dict[str, Any] | None = None  # e.g. the CLIP tokenizer's merges


@functools.lru_cache(maxsize=16)
def model_shapes(cfg: ModelConfig) -> dict:
    """The full Seer parameter tree of `cfg` as ShapeDtypeStructs (traced once per config, nothing allocated)."""
    from seer_jax.model.seer import param_shapes

    return param_shapes(cfg)


def module_shapes(cfg: ModelConfig, name: str) -> dict:
    return model_shapes(cfg)[name]


def check_fields(fields: dict[str, Any], cfg: ModelConfig, names: Sequence[str], what: str) -> None:
    """Raise unless the source's config fields equal the target config's (the message says how to align them)."""
    diff = [f"{n}: {what} has {fields[n]!r}, the config has {getattr(cfg, n)!r}"
            for n in names if n in fields and fields[n] != getattr(cfg, n)]
    if diff:
        sets = " ".join(f"--set model.{n}={fields[n]}" for n in names if n in fields and fields[n] != getattr(cfg, n))
        raise ConversionError(f"{what} does not match the model config:\n  " + "\n  ".join(diff)
                              + f"\n(pick a preset that matches, or pass {sets})")
