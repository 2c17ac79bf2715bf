"""Action de-normalisation from a checkpoint's `norm_stats`, read once on the host as an affine map.

The stats are `seer_contract.norm_stats.NormStats`; every normalisation mode is affine, so the policy graph
applies `arm * scale + offset` with the (scale, offset) of `norm_arrays`.
"""

from __future__ import annotations

import warnings
from typing import Mapping

import jax
import numpy as np

from seer_contract.norm_stats import NormStats


def norm_arrays(norm_stats: Mapping | None, dataset: str | None = None) -> dict[str, np.ndarray]:
    """{"arm_scale": (6,), "arm_offset": (6,)} of `dataset`'s normaliser in a checkpoint's `norm_stats` (any
    layout `NormStats.from_json` reads; `dataset` is required where several data sets are in other units)."""
    return NormStats.from_json(norm_stats).arm_affine(dataset)


def warn_if_no_stats(config, norm_stats: Mapping | None, where: str) -> None:
    """Warn when a checkpoint trained on normalised actions carries no stats (its actions stay normalised)."""
    if norm_stats is None and config.data.normalization != "none":
        warnings.warn(f"{where} has no normalisation stats but was trained with normalization="
                      f"{config.data.normalization!r}: the arm actions are left in normalised units", stacklevel=3)


def denormalize_arm(arm: jax.Array, norm: Mapping[str, jax.Array]) -> jax.Array:
    """Normalised arm values (..., 6) -> the dataset's standardized units (`norm` from `norm_arrays`)."""
    return arm * norm["arm_scale"] + norm["arm_offset"]
