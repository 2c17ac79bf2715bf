"""Per-host batches -> the global (accum, micro, ...) arrays a train step takes.

A source is any iterator of per-host numpy batches (the pipeline schema, see `seer_jax.train.synthetic`)
with `state()` and `restore(state)`: the data pipelines' iterator, or the synthetic source. Each process
reads its own `batch_size / process_count` samples; `GlobalBatches` checks them, tokenizes the instructions
(`text_tokens`), splits them into `grad_accum` micro-batches and assembles global sharded arrays.
"""

from __future__ import annotations

from typing import Callable, Iterator

import jax
import numpy as np

from seer_jax import parallel
from seer_jax.config import Config
from seer_jax.losses import FORESIGHT_KEY
from seer_jax.train.step import FEATURE_KEY

SCHEMA_KEYS = ("frames", "frame_mask", "state", "actions", "action_mask", "instruction")
# Frozen-feature batches (data.features_dir) carry stored MAE features and the foresight targets, no "frames".
FEATURE_SCHEMA_KEYS = (FEATURE_KEY, FORESIGHT_KEY) + SCHEMA_KEYS[1:]


def schema_keys(batch: dict) -> tuple[str, ...]:
    return FEATURE_SCHEMA_KEYS if FEATURE_KEY in batch else SCHEMA_KEYS


def per_host_batch_size(cfg: Config) -> int:
    t, n = cfg.train, jax.process_count()
    if t.batch_size % (t.grad_accum * n):
        raise ValueError(f"train.batch_size {t.batch_size} must be divisible by grad_accum ({t.grad_accum}) x "
                         f"processes ({n})")
    return t.batch_size // n


def check_batch(batch: dict, cfg: Config, batch_size: int) -> None:
    """Raise a ValueError naming the key when a per-host batch does not match the schema."""
    m = cfg.model
    keys = schema_keys(batch)
    missing = [k for k in keys if k not in batch]
    if missing:
        raise ValueError(f"the data source's batch lacks {missing}; it has {sorted(batch)}")
    mask = np.asarray(batch["frame_mask"])
    L = mask.shape[1] if mask.ndim == 2 else None
    need = max(m.seq_len, m.supervised_steps + cfg.data.future_steps)
    s, kp = m.image_size, m.supervised_steps
    expect = {
        "frame_mask": ((batch_size, L), np.bool_),
        "state": ((batch_size, L, m.state_dim), np.float32),
        "actions": ((batch_size, kp, m.action_pred_steps, 7), np.float32),
        "action_mask": ((batch_size, kp, m.action_pred_steps), np.bool_),
    }
    if keys is FEATURE_SCHEMA_KEYS:
        feats = np.asarray(batch[FEATURE_KEY])
        want = (batch_size, m.seq_len, 2, 1 + m.num_patches, m.vit_width)
        if feats.shape != want or feats.dtype.kind != "f":
            raise ValueError(f"batch[{FEATURE_KEY!r}] is {feats.dtype} {feats.shape}; expected float {want}")
        expect[FORESIGHT_KEY] = ((batch_size, kp, 2, s, s, 3), np.uint8)
    else:
        expect["frames"] = ((batch_size, L, 2, s, s, 3), np.uint8)
    for key, (shape, dtype) in expect.items():
        arr = np.asarray(batch[key])
        if arr.shape != shape or arr.dtype != dtype:
            raise ValueError(f"batch[{key!r}] is {arr.dtype} {arr.shape}; expected {np.dtype(dtype)} {shape}")
    if L < need:
        raise ValueError(f"the batch's windows hold {L} frames; the model needs {need} "
                         f"(max(K={m.seq_len}, K'={m.supervised_steps} + n={cfg.data.future_steps})): "
                         f"set data.window >= {need}")
    if np.shape(batch["instruction"]) != (batch_size,):
        raise ValueError(f"batch['instruction'] has shape {np.shape(batch['instruction'])}; expected ({batch_size},)")


class GlobalBatches:
    """Iterator of global train-step batches from a per-host `source`."""

    def __init__(self, source: Iterator[dict], cfg: Config, mesh, tokenize: Callable[[np.ndarray], np.ndarray],
                 grad_accum: int | None = None, batch_size: int | None = None,
                 extra: Callable[[dict, dict], dict] | None = None):
        """`extra(source batch, local batch) -> more (B, ...) arrays` adds keys (validation's diagnostics)."""
        self.source, self.cfg, self.mesh, self.tokenize, self.extra = source, cfg, mesh, tokenize, extra
        self.accum = cfg.train.grad_accum if grad_accum is None else grad_accum
        self.batch_size = per_host_batch_size(cfg) if batch_size is None else batch_size
        if self.batch_size % self.accum:
            raise ValueError(f"per-host batch {self.batch_size} is not divisible by grad_accum {self.accum}")

    def __iter__(self):
        return self

    def local(self) -> dict[str, np.ndarray]:
        """The next per-host batch, checked, with `text_tokens` in place of `instruction`."""
        batch = next(self.source)
        check_batch(batch, self.cfg, self.batch_size)
        out = {k: np.asarray(batch[k]) for k in schema_keys(batch) if k != "instruction"}
        out["text_tokens"] = self.tokenize(batch["instruction"])
        if self.extra is not None:
            out.update(self.extra(batch, out))
        return out

    def __next__(self) -> dict[str, jax.Array]:
        local = self.local()
        micro = {k: v.reshape(self.accum, v.shape[0] // self.accum, *v.shape[1:]) for k, v in local.items()}
        return parallel.global_batch(micro, self.mesh, batch_axis=1)

    def state(self) -> dict:
        return self.source.state()

    def restore(self, state: dict) -> None:
        self.source.restore(state)


def global_batches(source, cfg: Config, mesh, tokenize: Callable[[np.ndarray], np.ndarray]):
    """`GlobalBatches` over a per-host source, or the batches a source makes itself (a resident data set,
    `seer_jax.train.resident`)."""
    own = getattr(source, "global_batches", None)
    return own(cfg, mesh, tokenize) if own is not None else GlobalBatches(source, cfg, mesh, tokenize)


def fused_step(batches, train_step, state_shardings):
    """(step, inputs) for `state, metrics = step(state, next(inputs))`: `train_step` over `batches`, or, where
    the batches can make themselves inside jit (`ResidentBatches.fuse`), one jitted call doing both."""
    fuse = getattr(batches, "fuse", None)
    return fuse(train_step, state_shardings) if fuse is not None else (train_step, batches)
