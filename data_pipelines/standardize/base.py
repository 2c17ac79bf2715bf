"""What a dataset spec is at run time: a `DatasetSpec` that turns one raw RLDS episode into the frame schema.

Specs are written as TOML (`spec_file`, the format; `declarative`, how one becomes a `DatasetSpec`). A
spec names the two image keys it reads (decoded and resized by the reader before standardization), the
feature keys it needs (checked against the dataset's FeaturesDict when the dataset is opened, so a missing
key or a wrong shape stops before any reading), an optional episode filter (applied before images are
decoded; filtered episodes are counted and reported), the arm scaling of the reference's "fixed"
normalization, and the dataset's gripper meaning. `metadata()` (saved with the stats, and so in
checkpoints and exports) holds the whole normalized spec, so a policy knows the units it was trained in.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from data_pipelines.errors import DataError


class RawEpisode:
    """One RLDS episode as flat numpy arrays keyed by feature path ("steps/observation/robot_obs")."""

    def __init__(self, dataset: str, episode: str, arrays: dict[str, Any]):
        self.dataset, self.episode, self.arrays = dataset, episode, arrays

    def __contains__(self, key: str) -> bool:
        return key in self.arrays

    def get(self, key: str, shape: tuple | None = None) -> np.ndarray:
        """The array at `key`; with `shape` (per step, after the leading T), checked."""
        if key not in self.arrays:
            raise self.error(key, f"missing; the episode has {sorted(self.arrays)}")
        arr = np.asarray(self.arrays[key])
        if shape is not None and tuple(arr.shape[1:]) != tuple(shape):
            raise self.error(key, f"expected per-step shape {tuple(shape)}, got {tuple(arr.shape[1:])}")
        return arr

    def text(self, key: str) -> np.ndarray:
        """A string feature as an object array of str."""
        arr = self.get(key)
        return np.array([v.decode("utf-8") if isinstance(v, bytes) else str(v) for v in arr.reshape(-1)],
                        dtype=object).reshape(arr.shape)

    def scalar_text(self, key: str) -> str:
        v = self.get(key)
        v = v.item() if isinstance(v, np.ndarray) else v
        return v.decode("utf-8") if isinstance(v, bytes) else str(v)

    @property
    def num_steps(self) -> int:
        return int(np.asarray(self.get("steps/is_first")).shape[0])

    def error(self, key: str, message: str) -> DataError:
        return DataError(self.dataset, self.episode, key, message)


@dataclass(frozen=True)
class Standardized:
    """What a standardize function returns (images are added by the reader)."""

    state: np.ndarray  # (T, 7)
    action: np.ndarray  # (T, 7), gripper +1 open
    language: np.ndarray  # (T, M) object
    fingers: np.ndarray | None = None
    step: np.ndarray | None = None


@dataclass(frozen=True)
class DatasetSpec:
    name: str
    description: str
    builder_names: tuple[str, ...]  # builder names (or prefixes ending in "*") this spec applies to
    primary: str  # image feature key, e.g. "steps/observation/exterior_image_1_left"
    wrist: str | None
    required: dict[str, list]  # feature key -> what the spec's fields need of it (`declarative.Need`)
    standardize: Callable[[RawEpisode], Standardized]
    fixed_scale: tuple[float, ...]  # 6 arm multipliers of the "fixed" normalization
    gripper: dict  # the dataset's gripper command: source key, type, open_value, close_value
    keep: Callable | None = None  # tf function (episode dict of tensors) -> tf.bool
    keep_reason: str = ""  # why episodes are dropped, for the report ("not a success episode")
    fields: dict = field(default_factory=dict)  # the normalized spec (`spec_file.normalize`)

    def matches_name(self, builder_name: str) -> bool:
        for n in self.builder_names:
            if (n.endswith("*") and builder_name.startswith(n[:-1])) or builder_name == n:
                return True
        return False

    def metadata(self) -> dict:
        """JSON-able description saved with the stats and in checkpoints; "spec" is the whole normalized spec."""
        return {"standardize": self.name, "fixed_scale": list(self.fixed_scale), "gripper": dict(self.gripper),
                "primary": self.primary, "wrist": self.wrist, "spec": copy.deepcopy(self.fields),
                "internal_gripper": "action[..., 6] in [-1, 1], +1 = open; batch target = 1 if > 0 (open)"}
