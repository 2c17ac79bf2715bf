"""What the loader is asked to make: data sets, windows, augmentation, normalisation and batching, as data.

The loader (`data_pipelines.loader`) and the resident set take these specs, never a model's config; the
caller builds them (Seer: `seer_jax.data_specs.loader_spec(config)`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

from data_pipelines.assembly import Assembly
from data_pipelines.augment import AugmentSpec
from data_pipelines.windows import WindowSpec
from seer_contract.norm_stats import Normalization


# The model's options that decide what the frozen encoder computes (a feature store records their values).
ENCODER_FIELDS = ("image_size", "patch_size", "vit_width", "vit_depth", "vit_heads", "vit_mlp_ratio", "vision_dtype",
                  "vision_fp8", "vision_gelu")


@dataclass(frozen=True)
class FeatureSpec:
    """Frozen-feature mode: read stored MAE features (`data_pipelines.feature_store`) in place of pixels."""

    directory: str  # FEATURES_DIR, one store per data set under it
    encoder: Mapping[str, Any]  # the model's values of ENCODER_FIELDS, checked against each store


@dataclass(frozen=True)
class LoaderSpec:
    datasets: tuple[tuple[str, float], ...]  # (entry, mixture weight): builder names or directories, "...@spec"
    window: WindowSpec
    augment: AugmentSpec
    image_size: int  # S: frames are resized to S x S
    seq_len: int  # K: the frames the model reads (frozen-feature mode yields their features)
    future_steps: int  # n: the foresight target of step t is frame t + n
    gripper_width: bool  # state carries the two finger positions in place of the gripper value
    language: str  # "instruction", or a constant text given to every window
    normalization: Normalization
    batch_size: int  # the global batch of one yielded step
    seed: int
    data_dir: str | None  # where builder names are looked up
    skip_bad: bool  # skip bad episodes (counted) instead of stopping
    shuffle_buffer: int  # decoded frames held for shuffling, shared among the data sets by probability
    num_parallel_reads: int
    assembly: Assembly  # who writes the random-shift crops (`data_pipelines.assembly`)
    features: FeatureSpec | None  # None: pixels

    def needs_stats(self, num_sources: int) -> bool:
        """Whether the data sets' stats must be read (or computed): a stats-based mode, or a mixture's sizes."""
        return self.normalization in ("mean_std", "q01_q99") or num_sources > 1
