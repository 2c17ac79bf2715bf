"""Action de-normalisation from a checkpoint's `norm_stats`, read once on the host as an affine map.

De-normalisation is `data_pipelines.normalize.Normalizer.arm_inverse`. All its modes are affine, so
`norm_arrays` reads it as (scale, offset) and the policy graph applies `arm * scale + offset`.
"""

from __future__ import annotations

import warnings
from typing import Mapping

import jax
import numpy as np

from data_pipelines.normalize import Normalizer


def normalizer_from_stats(norm_stats: Mapping | None, dataset: str | None = None) -> Normalizer:
    """The `Normalizer` of a checkpoint's `norm_stats`; None gives the identity.

    `norm_stats` is a `Normalizer.metadata()` dict (mode, fixed_scale, action_stats) or the data loader's
    metadata ({"datasets": [{"name", "normalization", ...}, ...]}), from which `dataset` picks the entry
    (required when there are several: a mixture has one normaliser per dataset).
    """
    if norm_stats is None:
        if dataset is not None:
            raise ValueError(f"dataset {dataset!r} was asked for, but there are no normalisation stats")
        return Normalizer("none", (1.0,) * 6)
    entry = dataset_entry(norm_stats, dataset)
    if entry is not None:
        norm_stats = entry.get("normalization") or {}
    elif dataset is not None:
        raise ValueError(f"dataset {dataset!r} was asked for, but the stats describe a single normaliser")
    missing = [k for k in ("mode", "fixed_scale") if k not in norm_stats]
    if missing:
        raise ValueError(f"norm_stats lacks {missing}; expected data_pipelines Normalizer.metadata() "
                         f"(mode, fixed_scale, action_stats), got keys {sorted(norm_stats)}")
    return Normalizer(norm_stats["mode"], tuple(norm_stats["fixed_scale"]), norm_stats.get("action_stats") or None)


def dataset_entry(norm_stats: Mapping | None, dataset: str | None = None) -> Mapping | None:
    """The data loader's metadata entry of `dataset` in a checkpoint's `norm_stats`: its name, normaliser, stats
    and dataset spec ("spec"). With `dataset` None: the only entry, or the first where every entry has the same
    normaliser (several data sets in the same units, e.g. two build-sim sets). None when the stats are a bare
    `Normalizer.metadata()` dict or absent."""
    if norm_stats is None or "datasets" not in norm_stats:
        return None
    entries = list(norm_stats["datasets"])
    names = [e.get("name") for e in entries]
    if dataset is None and len(entries) > 1 and len({_arm_units(e) for e in entries}) == 1:
        return entries[0]
    if dataset is None and len(entries) != 1:
        raise ValueError(f"the normalisation stats describe the datasets {names}; choose one (dataset=...)")
    if dataset is not None and dataset not in names:
        raise ValueError(f"dataset {dataset!r} is not in the normalisation stats; they describe {names}")
    return entries[0 if dataset is None else names.index(dataset)]


def _arm_units(entry: Mapping) -> tuple:
    """What an entry's normaliser makes of a probe of arm values: equal for entries in the same units (a "fixed"
    normaliser ignores its data set's action stats)."""
    probe = np.linspace(-1.0, 1.0, 6, dtype=np.float32)
    return tuple(np.asarray(normalizer_from_stats(entry.get("normalization") or {}).arm_inverse(probe)).tolist())


def norm_arrays(norm_stats: Mapping | None, dataset: str | None = None) -> dict[str, np.ndarray]:
    """{"arm_scale": (6,), "arm_offset": (6,)} with `Normalizer.arm_inverse(x) == x * scale + offset`."""
    normalizer = normalizer_from_stats(norm_stats, dataset)
    inverse = normalizer.arm_inverse
    offset = np.asarray(inverse(np.zeros(6, np.float32)), np.float32)
    scale = np.asarray(inverse(np.ones(6, np.float32)), np.float32) - offset
    probe = np.linspace(-1.0, 1.0, 6, dtype=np.float32)
    if not np.allclose(inverse(probe), probe * scale + offset, rtol=1e-5, atol=1e-6):
        raise ValueError(f"the {normalizer.mode!r} de-normalisation is not affine; the policy graph "
                         f"supports affine modes only")
    return {"arm_scale": scale, "arm_offset": offset}


def warn_if_no_stats(config, norm_stats: Mapping | None, where: str) -> None:
    """Warn when a checkpoint trained on normalised actions carries no stats (its actions stay normalised)."""
    if norm_stats is None and config.data.normalization != "none":
        warnings.warn(f"{where} has no normalisation stats but was trained with normalization="
                      f"{config.data.normalization!r}: the arm actions are left in normalised units", stacklevel=3)


def denormalize_arm(arm: jax.Array, norm: Mapping[str, jax.Array]) -> jax.Array:
    """Normalised arm values (..., 6) -> the dataset's standardized units (`norm` from `norm_arrays`)."""
    return arm * norm["arm_scale"] + norm["arm_offset"]
