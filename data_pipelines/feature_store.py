"""The frozen-feature store: precomputed MAE features and foresight frames of a data set's episodes.

One directory per data set under the features directory (`data.features_dir`):

  FEATURES_DIR/<dataset>/features.json       format, feature dtype, encoder config and fingerprint, the
                                             source data set, and the stored episodes {key: num_steps}
  FEATURES_DIR/<dataset>/episodes/<key>.npz  vision_features (T, 2, 1 + P, width) float16 | float32:
                                             the frozen MAE's [CLS] and patch features, view 0 primary,
                                             view 1 wrist; frames (T, 2, S, S, 3) uint8: the frames at
                                             model size, whose t + n entries are the foresight targets

`<dataset>` is the source's builder name and `<key>` the source episode's `EpisodeIndex.key` (its shard file
and record offset), so a store serves any slice of the split it was computed on, and a mixture's data sets
share one features directory. `seer_jax.train.precompute` writes stores (`FeatureStoreWriter`);
`data_pipelines.source_features` reads them for training (`FeatureStore`).

Why one uncompressed .npz per episode rather than an extra TFDS data set: the pipeline reads, pools and
windows whole episodes by position, and a stored episode is large (about 0.9 MB a frame for the `seer`
preset, so a 1,000-step DROID episode is 0.9 GB, against protobuf's 2 GB limit on one serialized
tf.train.Example); an .npz is one read of raw arrays (no parsing or decoding), is keyed directly by the
source episode, is written atomically (temporary file, then rename: an interrupted precompute leaves only
complete episodes), and is read through `tf.io.gfile` on local disks and buckets alike. The frames are
stored raw (not JPEG) because they are loss targets: a lossy codec would change what the loss sees.

The fingerprint (`encoder_fingerprint`) is a SHA-256 of the MAE parameters; training compares it, and the
encoder config, with the model it trains (`FeatureStore.check_encoder`), since features of other weights
or another `vision_dtype` are not what the model's own encoder would compute.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from collections.abc import Mapping

import numpy as np

from data_pipelines.loader_spec import ENCODER_FIELDS
from data_pipelines.tf_setup import tf

FORMAT = "seer-jax/features/1"
METADATA = "features.json"
DTYPES = ("float16", "float32")
SHAPE_FIELDS = ("image_size", "patch_size", "vit_width")
# What the stores written before these options were recorded were computed with.
UNRECORDED = {"vision_fp8": False, "vision_gelu": "exact"}


class FeatureStoreError(ValueError):
    """A feature store is missing, malformed, or does not match the data or model it is used with."""


def _leaves(tree, prefix: str = ""):
    if isinstance(tree, Mapping):
        for k in sorted(tree):
            yield from _leaves(tree[k], f"{prefix}/{k}")
    else:
        yield prefix, np.ascontiguousarray(np.asarray(tree))


def encoder_fingerprint(vision_params) -> str:
    """"sha256:<hex>" of a (nested dict) parameter tree of numpy arrays: paths, dtypes, shapes and bytes."""
    h = hashlib.sha256()
    for path, arr in _leaves(vision_params):
        h.update(f"{path}:{arr.dtype.str}:{arr.shape};".encode())
        h.update(arr.tobytes())
    return "sha256:" + h.hexdigest()


def _write_atomic(path: str, data: bytes) -> None:
    tmp = f"{path}.tmp-{os.getpid()}"
    with tf.io.gfile.GFile(tmp, "wb") as f:
        f.write(data)
    tf.io.gfile.rename(tmp, path, overwrite=True)


def _read_metadata(directory: str) -> dict | None:
    path = os.path.join(directory, METADATA)
    if not tf.io.gfile.exists(path):
        return None
    with tf.io.gfile.GFile(path) as f:
        meta = json.load(f)
    if meta.get("format") != FORMAT:
        raise FeatureStoreError(f"{path}: not a feature store (format {meta.get('format')!r}, expected {FORMAT!r})")
    return meta


class FeatureStore:
    """A data set's stored features, read-only: `load(key) -> (vision_features, frames)`."""

    def __init__(self, features_dir: str, dataset: str):
        self.directory = os.path.join(os.fspath(features_dir), dataset)
        meta = _read_metadata(self.directory)
        if meta is None:
            raise FeatureStoreError(f"no feature store for data set {dataset!r} in {features_dir} (expected "
                                    f"{self.directory}/{METADATA}); write it with `seer-jax data precompute-features "
                                    f"--config PRESET --data DATASET --out {features_dir}`")
        self.meta = meta
        self.dtype = np.dtype(meta["dtype"])
        self.feature_shape = tuple(meta["feature_shape"])
        self.frame_shape = tuple(meta["frame_shape"])

    def __contains__(self, key: str) -> bool:
        return key in self.meta["episodes"]

    def load(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        """(vision_features (T, 2, 1 + P, width), frames (T, 2, S, S, 3) uint8) of the episode `key`."""
        path = os.path.join(self.directory, "episodes", f"{key}.npz")
        with tf.io.gfile.GFile(path, "rb") as f:
            with np.load(io.BytesIO(f.read())) as data:
                feats, frames = data["vision_features"], data["frames"]
        t = self.meta["episodes"][key]
        if feats.shape != (t, *self.feature_shape) or feats.dtype != self.dtype or frames.shape != (t, *self.frame_shape):
            raise FeatureStoreError(f"{path}: holds {feats.dtype} {feats.shape} features and {frames.shape} frames; "
                                    f"{METADATA} says {t} steps of {self.dtype} {self.feature_shape} and "
                                    f"{self.frame_shape}")
        return feats, frames

    def _encoder_diffs(self, encoder: Mapping, fields) -> list[str]:
        stored = {**UNRECORDED, **self.meta["encoder"]}
        return [f"model.{k}: store {stored.get(k)!r}, model {encoder[k]!r}" for k in fields
                if stored.get(k) != encoder[k]]

    def check_model(self, encoder: Mapping) -> None:
        """Stop when the stored shapes cannot feed a model whose `ENCODER_FIELDS` are `encoder` (image size,
        patch size, MAE width)."""
        diffs = self._encoder_diffs(encoder, SHAPE_FIELDS)
        if diffs:
            raise FeatureStoreError(f"the feature store {self.directory} cannot feed this model: " + "; ".join(diffs))

    def check_encoder(self, encoder: Mapping, fingerprint: str) -> None:
        """Stop when the features were computed by another encoder: options (`encoder`, the model's
        `ENCODER_FIELDS`) or weights (`fingerprint`)."""
        diffs = self._encoder_diffs(encoder, ENCODER_FIELDS)
        if self.meta["encoder_fingerprint"] != fingerprint:
            diffs.append(f"MAE weights: store {self.meta['encoder_fingerprint']}, model {fingerprint}")
        if diffs:
            raise FeatureStoreError(
                f"the feature store {self.directory} was computed by another encoder than the model's: "
                + "; ".join(diffs) + ". Precompute the features with this model's config and weights "
                "(train.init_from), or set data.features_check_encoder=false to train on them anyway")

    def summary(self) -> dict:
        """What a checkpoint records about the store it was trained from."""
        return {"directory": self.directory, "dtype": self.meta["dtype"],
                "encoder_fingerprint": self.meta["encoder_fingerprint"]}


class FeatureStoreWriter:
    """Adds episodes to a data set's store; `close(split)` writes the metadata.

    An existing store is extended when its dtype, encoder config and fingerprint are the given ones
    (episodes already stored are replaced), and refused otherwise unless `overwrite` (which removes it).
    """

    def __init__(self, features_dir: str, dataset: str, *, spec: str, builder_dir: str, dtype: str,
                 encoder: dict, fingerprint: str, feature_shape: tuple, frame_shape: tuple, overwrite: bool = False):
        if dtype not in DTYPES:
            raise FeatureStoreError(f"feature dtype {dtype!r} is not one of {DTYPES}")
        self.directory = os.path.join(os.fspath(features_dir), dataset)
        self.dtype = np.dtype(dtype)
        self.feature_shape, self.frame_shape = tuple(feature_shape), tuple(frame_shape)
        meta = {"format": FORMAT, "dataset": dataset, "spec": spec, "source_builder_dir": builder_dir,
                "dtype": dtype, "encoder": dict(encoder), "encoder_fingerprint": fingerprint,
                "feature_shape": list(self.feature_shape), "frame_shape": list(self.frame_shape),
                "bytes_per_frame": int(np.prod(self.feature_shape)) * self.dtype.itemsize + int(np.prod(self.frame_shape)),
                "splits": {}, "episodes": {}}
        old = _read_metadata(self.directory)
        if old is not None and overwrite:
            tf.io.gfile.rmtree(self.directory)
        elif old is not None:
            fixed = ("dataset", "dtype", "encoder", "encoder_fingerprint", "feature_shape", "frame_shape")
            diffs = [f"{k}: stored {old.get(k)!r}, now {meta[k]!r}" for k in fixed if old.get(k) != meta[k]]
            if diffs:
                raise FeatureStoreError(f"{self.directory} holds features of another kind ({'; '.join(diffs)}); "
                                        f"pass overwrite=True (--overwrite) to replace the store")
            meta["splits"], meta["episodes"] = old["splits"], old["episodes"]
        self.meta = meta
        self.frames_written = self.episodes_written = 0
        tf.io.gfile.makedirs(os.path.join(self.directory, "episodes"))

    def add(self, key: str, vision_features: np.ndarray, frames: np.ndarray) -> None:
        """Store one episode: vision_features (T, 2, 1 + P, width) in the store's dtype, frames (T, 2, S, S, 3)."""
        t = len(frames)
        if vision_features.shape != (t, *self.feature_shape) or vision_features.dtype != self.dtype:
            raise FeatureStoreError(f"episode {key}: features are {vision_features.dtype} {vision_features.shape}; "
                                    f"expected {self.dtype} {(t, *self.feature_shape)}")
        if frames.shape != (t, *self.frame_shape) or frames.dtype != np.uint8:
            raise FeatureStoreError(f"episode {key}: frames are {frames.dtype} {frames.shape}; expected uint8 "
                                    f"{(t, *self.frame_shape)}")
        if not np.isfinite(vision_features).all():
            raise FeatureStoreError(f"episode {key}: non-finite features in {self.dtype} (outside its range?); "
                                    f"store float32 instead")
        buf = io.BytesIO()
        np.savez(buf, vision_features=vision_features, frames=frames)
        _write_atomic(os.path.join(self.directory, "episodes", f"{key}.npz"), buf.getvalue())
        self.meta["episodes"][key] = t
        self.frames_written += t
        self.episodes_written += 1

    def close(self, split: str) -> str:
        """Record `split` as written (episodes and frames added since the last close); returns the directory."""
        self.meta["splits"][split] = {"episodes": self.episodes_written, "frames": self.frames_written}
        _write_atomic(os.path.join(self.directory, METADATA), json.dumps(self.meta, indent=1).encode())
        self.frames_written = self.episodes_written = 0
        return self.directory
