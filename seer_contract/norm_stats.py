"""Action normalisation: the normaliser training applies and inference inverts, and the stats that travel
with a checkpoint or an export.

Only the 6 arm values are normalised; the gripper (internal +1 open / -1 close, possibly continuous)
becomes the {0, 1} target with 1 = open (value > 0). Modes:
  fixed     arm * fixed_scale (per dataset: DROID/OXE 1/0.02 position, 1/0.05 orientation; CALVIN,
            LIBERO, TACO and our sim 1), no clipping (the reference)
  mean_std  (arm - mean) / std (std floored at 1e-6); dimensions with std < 1e-6 stay at 0
  q01_q99   2 (arm - q01) / (q99 - q01) - 1, clipped to [-1, 1] (Octo's bounds mode)
  none      arm as standardized
State is never normalised (the model's state encoder sees it raw, as in the reference).

`NormStats` is what the data loader writes into its metadata, the checkpoint keeps as its `norm_stats`
item and an export as norm_stats.json. `NormStats.from_json` reads every layout found on disk:
  loader     {"datasets": [entry, ...], "window": ..., "image_size": ..., ...}, an entry being
             {"name", "builder_dir", "split", "weight", "probability", "spec" (DatasetSpec.metadata()),
              "normalization" (Normalizer.metadata()), "stats" (the data set's stats file, or null),
              and in frozen-feature mode "feature_store"}; hand-written and older files hold only some keys
  normalizer a bare Normalizer.metadata() dict {"mode", "fixed_scale", "action_stats"}
  absent     null: no stats, the identity
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, Literal, Mapping, get_args

import numpy as np

# fixed: arm * the dataset's fixed scale (the reference); mean_std, q01_q99: from the dataset's action
# stats; none: as standardized.
Normalization = Literal["fixed", "mean_std", "q01_q99", "none"]
MODES: tuple[str, ...] = get_args(Normalization)  # also the modes a saved norm-stats file may name
EPS = 1e-6
ACTION_STATS = ("mean", "std", "q01", "q99")


@dataclass(frozen=True)
class Normalizer:
    mode: str
    fixed_scale: tuple[float, ...]
    stats: dict | None = None  # the "action" part of a stats file: mean, std, q01, q99 (7 values each)

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"normalization {self.mode!r} is not one of {MODES}")
        if self.mode in ("mean_std", "q01_q99") and not self.stats:
            raise ValueError(f"normalization {self.mode!r} needs dataset stats (run `seer-jax data stats`)")

    def _arrays(self):
        s = self.stats
        if self.mode == "mean_std":
            return np.asarray(s["mean"][:6], np.float32), np.maximum(np.asarray(s["std"][:6], np.float32), EPS)
        lo, hi = np.asarray(s["q01"][:6], np.float32), np.asarray(s["q99"][:6], np.float32)
        return lo, np.maximum(hi - lo, EPS)

    def arm(self, arm: np.ndarray) -> np.ndarray:
        arm = np.asarray(arm, np.float32)
        if self.mode == "none":
            return arm
        if self.mode == "fixed":
            return arm * np.asarray(self.fixed_scale, np.float32)
        a, b = self._arrays()
        if self.mode == "mean_std":
            return (arm - a) / b
        return np.clip(2.0 * (arm - a) / b - 1.0, -1.0, 1.0)

    def arm_inverse(self, arm: np.ndarray) -> np.ndarray:
        """Normalised arm values back to the standardized units (for the policy)."""
        arm = np.asarray(arm, np.float32)
        if self.mode == "none":
            return arm
        if self.mode == "fixed":
            return arm / np.asarray(self.fixed_scale, np.float32)
        a, b = self._arrays()
        if self.mode == "mean_std":
            return arm * b + a
        return (arm + 1.0) / 2.0 * b + a

    def arm_affine(self) -> dict[str, np.ndarray]:
        """{"arm_scale": (6,), "arm_offset": (6,)} with `arm_inverse(x) == x * scale + offset` (every mode is
        affine), what the policy graph applies."""
        offset = np.asarray(self.arm_inverse(np.zeros(6, np.float32)), np.float32)
        scale = np.asarray(self.arm_inverse(np.ones(6, np.float32)), np.float32) - offset
        probe = np.linspace(-1.0, 1.0, 6, dtype=np.float32)
        if not np.allclose(self.arm_inverse(probe), probe * scale + offset, rtol=1e-5, atol=1e-6):
            raise ValueError(f"the {self.mode!r} de-normalisation is not affine; the policy graph "
                             f"supports affine modes only")
        return {"arm_scale": scale, "arm_offset": offset}

    def __call__(self, action: np.ndarray) -> np.ndarray:
        """(..., 7) standardized actions -> (..., 7): normalised arm, gripper target in {0, 1} (1 = open)."""
        action = np.asarray(action, np.float32)
        grip = (action[..., 6:7] > 0).astype(np.float32)
        return np.concatenate([self.arm(action[..., :6]), grip], axis=-1)

    def metadata(self) -> dict:
        return {"mode": self.mode, "fixed_scale": list(self.fixed_scale),
                "action_stats": {k: list(map(float, v)) for k, v in (self.stats or {}).items()
                                 if k in ACTION_STATS}}

    @staticmethod
    def from_metadata(meta: Mapping) -> "Normalizer":
        """The normaliser of a `metadata()` dict (action_stats may be absent)."""
        missing = [k for k in ("mode", "fixed_scale") if k not in meta]
        if missing:
            raise ValueError(f"norm_stats lacks {missing}; expected Normalizer.metadata() "
                             f"(mode, fixed_scale, action_stats), got keys {sorted(meta)}")
        return Normalizer(meta["mode"], tuple(meta["fixed_scale"]), meta.get("action_stats") or None)


IDENTITY = Normalizer("none", (1.0,) * 6)


@dataclass(frozen=True)
class DatasetNorm:
    """One data set's entry: where it was read from, its spec, its normaliser and its stats."""

    name: str | None = None
    builder_dir: str | None = None
    split: str | None = None
    weight: float | None = None
    probability: float | None = None
    spec: dict | None = None  # DatasetSpec.metadata(): units, gripper meaning, the spec's fields
    normalization: dict | None = None  # Normalizer.metadata()
    stats: dict | None = None  # the data set's stats file (`data_pipelines.stats`), None where none was needed
    feature_store: dict | None = None  # frozen-feature mode: FeatureStore.summary()

    def normalizer(self) -> Normalizer:
        return Normalizer.from_metadata(self.normalization or {})

    def to_json(self) -> dict:
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "feature_store"}
        return {**out, **({"feature_store": self.feature_store} if self.feature_store is not None else {})}

    @staticmethod
    def from_json(entry: Mapping) -> "DatasetNorm":
        return DatasetNorm(**{f.name: entry.get(f.name) for f in fields(DatasetNorm)})


@dataclass(frozen=True)
class NormStats:
    """The normalisation stats of a run (see the module docstring for the layouts)."""

    layout: Literal["loader", "normalizer", "absent"] = "absent"
    datasets: tuple[DatasetNorm, ...] = ()  # the loader layout's data sets
    # the loader layout's other keys: window, image_size, gripper_width, language, batch_size_per_process,
    # process_count, and from a resident set "resident"
    loader: dict[str, Any] = field(default_factory=dict)
    normalization: dict | None = None  # the normalizer layout's Normalizer.metadata()

    @staticmethod
    def from_json(obj: Mapping | None) -> "NormStats":
        if obj is None:
            return NormStats()
        if "datasets" not in obj:
            return NormStats("normalizer", normalization=dict(obj))
        return NormStats("loader", tuple(DatasetNorm.from_json(e) for e in obj["datasets"] or ()),
                         {k: v for k, v in obj.items() if k != "datasets"})

    def to_json(self) -> dict | None:
        if self.layout == "absent":
            return None
        if self.layout == "normalizer":
            return dict(self.normalization)
        return {"datasets": [d.to_json() for d in self.datasets], **self.loader}

    @property
    def names(self) -> list[str | None]:
        return [d.name for d in self.datasets]

    def stats(self) -> list[dict | None] | None:
        """Per data set, the stats to rebuild the same normalisers (a resumed run's loader takes them); None
        for the normalizer and absent layouts."""
        return [d.stats for d in self.datasets] if self.layout == "loader" else None

    def entry(self, dataset: str | None = None) -> DatasetNorm | None:
        """The entry of `dataset`. With `dataset` None: the only entry, or the first where every entry has the
        same normaliser (several data sets in the same units, e.g. two build-sim sets). None for the normalizer
        and absent layouts."""
        if self.layout != "loader":
            return None
        entries, names = self.datasets, self.names
        if dataset is None and len(entries) > 1 and len({_arm_units(e) for e in entries}) == 1:
            return entries[0]
        if dataset is None and len(entries) != 1:
            raise ValueError(f"the normalisation stats describe the datasets {names}; choose one (dataset=...)")
        if dataset is not None and dataset not in names:
            raise ValueError(f"dataset {dataset!r} is not in the normalisation stats; they describe {names}")
        return entries[0 if dataset is None else names.index(dataset)]

    def normalizer(self, dataset: str | None = None) -> Normalizer:
        """The normaliser of `dataset` (see `entry`; required where there are several in other units); the
        identity for absent stats."""
        if self.layout == "absent":
            if dataset is not None:
                raise ValueError(f"dataset {dataset!r} was asked for, but there are no normalisation stats")
            return IDENTITY
        if self.layout == "normalizer":
            if dataset is not None:
                raise ValueError(f"dataset {dataset!r} was asked for, but the stats describe a single normaliser")
            return Normalizer.from_metadata(self.normalization)
        return self.entry(dataset).normalizer()

    def arm_affine(self, dataset: str | None = None) -> dict[str, np.ndarray]:
        """The policy's de-normalisation of `dataset`'s actions: {"arm_scale": (6,), "arm_offset": (6,)}."""
        return self.normalizer(dataset).arm_affine()

    def spec_changes(self, current: "NormStats") -> list[tuple[str | None, list[str]]]:
        """(data set name, changed spec keys) of each data set `current` reads with another dataset spec than
        these stats were made with (entries paired in order; data sets without a spec on either side skipped)."""
        out = []
        for old, new in zip(self.datasets, current.datasets):
            a, b = old.spec, new.spec
            if a is not None and b is not None and a != b:
                out.append((new.name, sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))))
        return out


def _arm_units(entry: DatasetNorm) -> tuple:
    """What an entry's normaliser makes of a probe of arm values: equal for entries in the same units (a "fixed"
    normaliser ignores its data set's action stats)."""
    probe = np.linspace(-1.0, 1.0, 6, dtype=np.float32)
    return tuple(np.asarray(entry.normalizer().arm_inverse(probe)).tolist())
