"""`seer-jax data precompute-features`: the frozen MAE run once over every frame of a data set, stored for
frozen-feature training (`data.features_dir`; the store's format is `data_pipelines.feature_store`).

The encoder is the one `seer-jax train` with the same config starts from: the vision encoder of
`train.init_from` (a converted or pretraining checkpoint), else the random initialisation from
`train.seed` (tests and benchmarks only). The frames are what the pixel path gives the model without
augmentation: both views resized CLIP-style to `model.image_size` (black where a data set has no wrist
view). The features are `Seer.vision_features` of their CLIP-normalised pixels, jitted, computed in
`model.vision_dtype`, `batch_size` frames (x 2 views) per call, and cast to the store dtype on the device.
"""

from __future__ import annotations

import time
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
from tqdm import tqdm
import numpy as np

from seer_jax.config import Config
from seer_jax.model.seer import Seer, clip_normalize, init_params


def encoder_params(cfg: Config) -> dict:
    """Seer params whose vision encoder is the one a training run of `cfg` starts from."""
    params = init_params(cfg.model, jax.random.key(cfg.train.seed))
    if cfg.train.init_from:
        from seer_jax.checkpoint import load_checkpoint

        loaded = load_checkpoint(cfg.train.init_from)["params"]
        if "vision_encoder" not in loaded:
            raise ValueError(f"train.init_from={cfg.train.init_from} has no vision_encoder parameters")
        params = {**params, "vision_encoder": loaded["vision_encoder"]}
    return params


def make_encoder(model_cfg, dtype: str) -> Callable:
    """jit(encode)(params, frames (N, 2, S, S, 3) uint8) -> MAE features (N, 2, 1 + P, width) in `dtype`."""
    model = Seer(model_cfg)

    def encode(params, frames):
        feats = model.apply({"params": params}, clip_normalize(frames)[:, None], method=Seer.vision_features)
        return feats[:, 0].astype(dtype)

    return jax.jit(encode)


def trajectory_frames(traj) -> np.ndarray:
    """(T, 2, S, S, 3) uint8: the primary and wrist views of an unpadded trajectory (black without a wrist)."""
    wrist = traj.wrist if traj.wrist is not None else np.zeros_like(traj.primary)
    return np.stack([traj.primary, wrist], axis=1)


def episode_features(encode: Callable, params, frames: np.ndarray, batch_size: int) -> np.ndarray:
    """Features of every frame, `batch_size` frames per call (the last call zero-padded to that size)."""
    outs = []
    for lo in range(0, len(frames), batch_size):
        chunk = frames[lo:lo + batch_size]
        pad = batch_size - len(chunk)
        if pad:
            chunk = np.concatenate([chunk, np.zeros((pad, *chunk.shape[1:]), chunk.dtype)])
        outs.append(encode(params, jnp.asarray(chunk))[:batch_size - pad])
    return np.concatenate(jax.device_get(outs))


def precompute_features(cfg: Config, out_dir: str, splits: Sequence[str] = ("train",), batch_size: int = 64,
                        dtype: str = "float16", overwrite: bool = False, log: Callable[[str], None] = print) -> list:
    """Store the features of every kept episode of `splits` of each of cfg's data sets in `out_dir`;
    returns one report per (data set, split)."""
    from data_pipelines.feature_store import FeatureStoreWriter, encoder_fingerprint
    from data_pipelines.source_tfds import TfdsSource
    from seer_jax.data_specs import dataset_entries, encoder_config

    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    m, d = cfg.model, cfg.data
    params = jax.device_put(encoder_params(cfg), jax.devices()[0])
    fingerprint = encoder_fingerprint(jax.device_get(params["vision_encoder"]))
    encode = make_encoder(m, dtype)
    reports = []
    for entry, _ in dataset_entries(cfg):
        writer = None
        for split in splits:
            t0 = time.perf_counter()
            source = TfdsSource(entry, d.data_dir, split, m.image_size, num_parallel_reads=d.num_parallel_reads,
                                skip_bad=d.skip_bad)
            if writer is None:
                writer = FeatureStoreWriter(
                    out_dir, source.name, spec=source.spec.name, builder_dir=source.builder_dir, dtype=dtype,
                    encoder=encoder_config(m), fingerprint=fingerprint,
                    feature_shape=(2, 1 + m.num_patches, m.vit_width), frame_shape=(2, m.image_size, m.image_size, 3),
                    overwrite=overwrite)
            skipped = 0
            for item in tqdm(source.read(source.positions), total=len(source.positions),
                             desc=f"features {source.name}/{split}", unit="ep"):
                if item.trajectory is None:  # filtered by the spec, or bad with data.skip_bad
                    skipped += 1
                    continue
                pixels = trajectory_frames(item.trajectory)
                writer.add(source.index.key(item.pos), episode_features(encode, params, pixels, batch_size), pixels)
            per_frame, episodes, frames = writer.meta["bytes_per_frame"], writer.episodes_written, writer.frames_written
            directory = writer.close(split)
            seconds = time.perf_counter() - t0
            report = {"dataset": source.name, "split": split, "directory": directory, "episodes": episodes,
                      "frames": frames, "skipped": skipped, "bytes": per_frame * frames, "bytes_per_frame": per_frame,
                      "seconds": seconds, "encoder_fingerprint": fingerprint}
            log(f"{source.name} {split}: {frames} frames of {episodes} episodes ({skipped} filtered or skipped), "
                f"{per_frame * frames / 2**30:.2f} GiB ({per_frame / 2**10:.0f} KiB a frame) in {seconds:.0f} s "
                f"-> {directory}")
            reports.append(report)
    return reports
