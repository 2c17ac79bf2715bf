"""A Seer `Config` -> the specs of its data: the one place that reads config.data and config.model for them.

`loader_spec(cfg)` is what `data_pipelines.loader.make_iterator` / `from_directory` / `from_trajectories`
and the resident set (`seer_jax.train.resident`) take; it is made of `window_spec(cfg)` (checked against
what the model and the losses read), `augment_spec(cfg.data)` and, in frozen-feature mode, the encoder the
feature stores must match (`encoder_config(cfg.model)`). `batch_spec(cfg)` is the batch contract the
train step checks every batch against (`seer_contract.batch`).
"""

from __future__ import annotations

from data_pipelines.augment import AugmentSpec
from data_pipelines.loader_spec import ENCODER_FIELDS, FeatureSpec, LoaderSpec
from data_pipelines.mixtures import get_mixture
from data_pipelines.windows import WindowSpec
from seer_contract.batch import BatchSpec, window_needed
from seer_jax.config import Config, DataConfig, ModelConfig


def dataset_entries(cfg: Config) -> list[tuple[str, float]]:
    """(dataset entry, mixture weight) pairs of a config's data.datasets or data.mixture."""
    d = cfg.data
    if d.mixture and d.datasets:
        raise ValueError("set either data.mixture or data.datasets, not both")
    if d.mixture:
        return list(get_mixture(d.mixture))
    if not d.datasets:
        raise ValueError("no data: set data.datasets (builder names or directories) or data.mixture")
    weights = list(d.weights) if d.weights else [1.0] * len(d.datasets)
    if len(weights) != len(d.datasets):
        raise ValueError(f"data.weights has {len(weights)} values for {len(d.datasets)} datasets")
    return list(zip(d.datasets, weights))


def window_spec(cfg: Config) -> WindowSpec:
    """The window spec of a Config, checked against what the model and losses read."""
    m, d = cfg.model, cfg.data
    length, kp, n = d.window, m.supervised_steps, d.future_steps
    if length < window_needed(m.seq_len, kp, n):
        raise ValueError(f"data.window={length} < max(K, K' + n) = max({m.seq_len}, {kp} + {n}): the model reads "
                         f"K frames and the foresight targets t + n must stay inside the window")
    if m.atten_goal_state and length < kp + d.goal_offset:
        raise ValueError(f"data.window={length} < K' + goal_offset = {kp} + {d.goal_offset}: goal states would "
                         f"leave the window")
    return WindowSpec(length=length, supervised=kp, chunk=m.action_pred_steps, pad_mask=d.pad_mask)


def augment_spec(d: DataConfig) -> AugmentSpec:
    return AugmentSpec(pads=(d.rgb_pad, d.gripper_pad), shift_mode=d.shift_mode, crop_scale=d.crop_scale,
                       color_jitter=d.color_jitter)


def encoder_config(m: ModelConfig) -> dict:
    """The model's options that decide the frozen MAE's features (what a feature store records and is checked
    against)."""
    return {k: getattr(m, k) for k in ENCODER_FIELDS}


def batch_spec(cfg: Config) -> BatchSpec:
    """The per-host batch a config trains on (`seer_contract.batch`)."""
    m = cfg.model
    return BatchSpec(seq_len=m.seq_len, supervised=m.supervised_steps, future_steps=cfg.data.future_steps,
                     chunk=m.action_pred_steps, image_size=m.image_size, state_dim=m.state_dim,
                     num_patches=m.num_patches, vit_width=m.vit_width, windows_per_clip=cfg.data.windows_per_clip)


def loader_spec(cfg: Config) -> LoaderSpec:
    """What the loader makes for `cfg`: its data sets (none where the config names none: `from_directory`
    gives one), windows, augmentation, normalisation and the global batch of one step
    (train.batch_size / train.grad_accum)."""
    m, d, t = cfg.model, cfg.data, cfg.train
    return LoaderSpec(
        datasets=tuple(dataset_entries(cfg)) if d.datasets or d.mixture else (), window=window_spec(cfg),
        augment=augment_spec(d), image_size=m.image_size, seq_len=m.seq_len, future_steps=d.future_steps,
        gripper_width=m.gripper_width, language=d.language, normalization=d.normalization,
        batch_size=t.batch_size // max(1, t.grad_accum), seed=d.seed, data_dir=d.data_dir, skip_bad=d.skip_bad,
        shuffle_buffer=d.shuffle_buffer, num_parallel_reads=d.num_parallel_reads, assembly=d.assembly,
        features=FeatureSpec(d.features_dir, encoder_config(m)) if d.features_dir else None)
