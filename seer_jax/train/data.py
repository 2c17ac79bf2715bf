"""Per-host batches -> the global (accum, micro, ...) arrays a train step takes.

A source is any iterator of per-host numpy batches (the batch contract, `seer_contract.batch`)
with `state()` and `restore(state)`: the data pipelines' iterator, or the synthetic source. Each process
reads its own `batch_size / process_count` samples; `GlobalBatches` checks them, tokenizes the instructions
(`text_tokens`), splits them into `grad_accum` micro-batches and assembles global sharded arrays.
"""

from __future__ import annotations

from typing import Callable, Iterator

import jax
import numpy as np

from seer_contract.batch import INSTRUCTION, keys_of, per_host_batch
from seer_jax import parallel
from seer_jax.config import Config
from seer_jax.data_specs import batch_spec


def per_host_batch_size(cfg: Config) -> int:
    return per_host_batch(cfg.train.batch_size, jax.process_count(), cfg.train.grad_accum)


class GlobalBatches:
    """Iterator of global train-step batches from a per-host `source`."""

    def __init__(self, source: Iterator[dict], cfg: Config, mesh, tokenize: Callable[[np.ndarray], np.ndarray],
                 grad_accum: int | None = None, batch_size: int | None = None,
                 extra: Callable[[dict, dict], dict] | None = None):
        """`extra(source batch, local batch) -> more (B, ...) arrays` adds keys (validation's diagnostics)."""
        self.source, self.cfg, self.mesh, self.tokenize, self.extra = source, cfg, mesh, tokenize, extra
        self.accum = cfg.train.grad_accum if grad_accum is None else grad_accum
        self.batch_size = per_host_batch_size(cfg) if batch_size is None else batch_size
        per_host_batch(self.batch_size, 1, self.accum)
        self.spec = batch_spec(cfg)

    def __iter__(self):
        return self

    def local(self) -> dict[str, np.ndarray]:
        """The next per-host batch, checked, with `text_tokens` in place of `instruction`."""
        batch = next(self.source)
        self.spec.check_batch(batch, self.batch_size)
        out = {k: np.asarray(batch[k]) for k in keys_of(batch) if k != INSTRUCTION}
        out["text_tokens"] = self.tokenize(batch[INSTRUCTION])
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
