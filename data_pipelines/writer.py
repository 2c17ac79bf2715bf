"""Write RLDS episodes as a TFDS dataset that `tfds.builder_from_directory` reads.

`write_rlds(out_dir, name, features, episodes)` streams episodes (a generator is fine: nothing is held in
memory beyond the current episode) into `out_dir/name/<version>/`, with episode order kept as given (no
shuffling at write time; the loader shuffles). Before TFDS encodes an episode, its structure is checked
against `features`, so a missing key, a wrong shape or an empty episode stops with a message naming the
dataset, the episode index and the key. Values themselves (NaN, corrupt image bytes) are written as given:
judging them is the reader's job (`data_pipelines.validate`), and the tests rely on writing bad data.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from data_pipelines.tf_setup import tf, tfds


class EpisodeFormatError(ValueError):
    """An episode does not match the FeaturesDict it is written with."""


def _check(feature, value, where: str) -> None:
    """Check `value` against `feature` recursively; `where` names the dataset, episode and key."""
    F = tfds.features
    if isinstance(feature, F.Dataset):
        if not isinstance(value, (list, tuple)):
            raise EpisodeFormatError(f"{where}: expected a list of step dicts, got {type(value).__name__}")
        if len(value) == 0:
            raise EpisodeFormatError(f"{where}: empty (an RLDS episode needs at least one step)")
        for i, step in enumerate(value):
            _check(feature.feature, step, f"{where}[{i}]")
        return
    if isinstance(feature, F.FeaturesDict):
        if not isinstance(value, Mapping):
            raise EpisodeFormatError(f"{where}: expected a dict, got {type(value).__name__}")
        expected, given = set(feature.keys()), set(value.keys())
        if expected - given:
            raise EpisodeFormatError(f"{where}: missing key(s) {sorted(expected - given)}")
        if given - expected:
            raise EpisodeFormatError(f"{where}: unexpected key(s) {sorted(given - expected)}; "
                                     f"the FeaturesDict has {sorted(expected)}")
        for k in feature.keys():
            _check(feature[k], value[k], f"{where}/{k}")
        return
    if isinstance(feature, F.Text):
        if not isinstance(value, (str, bytes, np.str_, np.bytes_)):
            raise EpisodeFormatError(f"{where}: expected a string, got {type(value).__name__}")
        return
    if isinstance(feature, F.Image):
        if isinstance(value, (bytes, str, os.PathLike)):
            return  # encoded image bytes or a path: TFDS stores them as they are
        arr = np.asarray(value)
        _check_shape(arr, feature.shape, where)
        if arr.dtype != np.uint8:
            raise EpisodeFormatError(f"{where}: image must be uint8, got {arr.dtype}")
        return
    if isinstance(feature, F.Tensor):  # Scalar is a Tensor of shape ()
        arr = np.asarray(value)
        _check_shape(arr, feature.shape, where)
        want = np.dtype(feature.np_dtype)
        if want.kind != arr.dtype.kind and not (want.kind == "f" and arr.dtype.kind in "iu"):
            raise EpisodeFormatError(f"{where}: expected dtype {want}, got {arr.dtype}")
        return
    # Other connectors (ClassLabel, Sequence, ...) are encoded by TFDS, which reports its own errors.


def _check_shape(arr: np.ndarray, shape: tuple, where: str) -> None:
    if len(arr.shape) != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        raise EpisodeFormatError(f"{where}: expected shape {tuple(shape)}, got {arr.shape}")


class _SilentBuilder(tfds.dataset_builders.AdhocBuilder, skip_registration=True):
    """TFDS's ad-hoc builder without its console lines "Downloading and preparing dataset ..." (nothing is
    downloaded) and "... downloaded and prepared"; the caller reports what was written."""

    def _log_download_bytes(self) -> None:
        pass

    def _log_download_done(self) -> None:
        pass


def _no_empty_variant_warning(record: logging.LogRecord) -> bool:
    return not str(record.msg).startswith("Variant folder")  # the version folder of the set being written


@contextlib.contextmanager
def _quiet_tfds():
    """TFDS's progress bars off (the caller draws one) and its warning about the unfinished version folder
    dropped, for the duration of a write."""
    from tensorflow_datasets.core.utils import tqdm_utils

    bars = getattr(tqdm_utils, "_active", True)
    tfds.display_progress_bar(False)
    absl = logging.getLogger("absl")
    absl.addFilter(_no_empty_variant_warning)
    try:
        yield
    finally:
        absl.removeFilter(_no_empty_variant_warning)
        tfds.display_progress_bar(bars)


def _keyed(dataset: str, split: str, features, episodes: Iterable[dict]):
    for i, ep in enumerate(episodes):
        _check(features, ep, f"dataset {dataset!r} split {split!r} episode {i}")
        yield f"{i:08d}", ep


def write_rlds(
    out_dir: str | os.PathLike,
    name: str,
    features,
    episodes: Iterable[dict] | Mapping[str, Iterable[dict]],
    split: str = "train",
    description: str = "",
    *,
    version: str = "1.0.0",
    num_shards: int | None = None,
    max_shard_size: int = 256 << 20,
    overwrite: bool = False,
) -> str:
    """Write RLDS episodes as a TFDS dataset and return its builder directory.

    Args:
      out_dir: the TFDS data dir; the dataset lands in `out_dir/name/version/`.
      name: the dataset name (a TFDS name: lower-case letters, digits and underscores).
      features: a `tfds.features.FeaturesDict` with `steps` (a `tfds.features.Dataset`) and optionally
        `episode_metadata`.
      episodes: an iterable of `{"steps": [step dict, ...], "episode_metadata": {...}}` written to `split`,
        or a mapping split name -> such an iterable to write several splits at once.
      split: the split name when `episodes` is a single iterable.
      description: stored in the dataset info.
      version: the TFDS version directory.
      num_shards: force this many shards per split (more shards read in parallel better); default: TFDS
        picks from `max_shard_size`.
      max_shard_size: the largest shard TFDS writes, in bytes.
      overwrite: replace an existing dataset of that name and version instead of stopping.
    Returns:
      the builder directory, for `tfds.builder_from_directory`.
    """
    if not isinstance(features, tfds.features.FeaturesDict) or "steps" not in features.keys():
        raise EpisodeFormatError(f"dataset {name!r}: features must be a tfds.features.FeaturesDict with a "
                                 f"'steps' key (a tfds.features.Dataset)")
    if not isinstance(features["steps"], tfds.features.Dataset):
        raise EpisodeFormatError(f"dataset {name!r}: features['steps'] must be a tfds.features.Dataset, "
                                 f"got {type(features['steps']).__name__}")
    splits = dict(episodes) if isinstance(episodes, Mapping) else {split: episodes}
    builder_dir = os.path.join(os.fspath(out_dir), name, version)
    if os.path.exists(os.path.join(builder_dir, "dataset_info.json")):
        if not overwrite:
            raise FileExistsError(f"dataset {name!r} already exists at {builder_dir}; pass overwrite=True "
                                  f"(or --overwrite) to replace it")
        tf.io.gfile.rmtree(builder_dir)
    split_datasets = {s: _keyed(name, s, features, eps) for s, eps in splits.items()}
    config = tfds.download.DownloadConfig(num_shards=num_shards, max_shard_size=max_shard_size)
    with _quiet_tfds():
        builder = _SilentBuilder(
            name=name, version=version, features=features, split_datasets=split_datasets,
            data_dir=os.fspath(out_dir), description=description or f"{name} (RLDS, written by seer-jax)",
            disable_shuffling=True,
        )
        builder.download_and_prepare(download_config=config)
    return os.fspath(builder.data_dir)


def rlds_features(step: dict[str, Any], episode_metadata: dict[str, Any] | None = None):
    """Build an RLDS FeaturesDict from step feature connectors (adds is_first/is_last/is_terminal)."""
    step = dict(step)
    for k in ("is_first", "is_last", "is_terminal"):
        step.setdefault(k, tfds.features.Scalar(dtype=np.bool_))
    top: dict[str, Any] = {"steps": tfds.features.Dataset(step)}
    if episode_metadata:
        top["episode_metadata"] = episode_metadata
    return tfds.features.FeaturesDict(top)
