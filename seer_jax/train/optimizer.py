"""The optimizer of the reference recipe (its section 4), over the trainable half of the parameters only.

AdamW (b1 0.9, b2 0.999, eps 1e-8) with decoupled weight decay on every trainable tensor (biases, norms,
tokens and position embeddings included, as the reference), a linear warmup from 0 then a half-cosine to 0,
stepped once per optimizer step (the first step runs at LR 0, as the reference). The global-norm clip is
applied to the effective-batch gradient here; `clip_per_microbatch` moves it into the accumulation loop
(`seer_jax.train.step`), which is what the reference does. The frozen encoders are never given to the
optimizer, so it keeps no state for them.

`train.encoder_lr_scale` scales the updates of the trained encoders (`train.train_encoders`) after AdamW: their
learning rate (and weight decay) is that fraction of the schedule's.

`train.flat_optimizer` runs the same update over one vector that holds every trainable tensor raveled
(`optax.flatten`): a few large kernels instead of a few per tensor. Its state is that one vector's, so a
checkpoint written with it resumes only with it.
"""

from __future__ import annotations

import jax
import optax

from seer_jax.config import ENCODERS, TrainConfig


def lr_schedule(tcfg: TrainConfig) -> optax.Schedule:
    if not 0 <= tcfg.warmup_steps <= tcfg.total_steps:
        raise ValueError(f"warmup_steps {tcfg.warmup_steps} must be within [0, total_steps {tcfg.total_steps}]")
    return optax.warmup_cosine_decay_schedule(
        init_value=0.0, peak_value=tcfg.lr, warmup_steps=tcfg.warmup_steps, decay_steps=tcfg.total_steps,
        end_value=0.0)


def make_optimizer(tcfg: TrainConfig) -> optax.GradientTransformation:
    optimizer = optax.adamw(lr_schedule(tcfg), b1=tcfg.b1, b2=tcfg.b2, eps=tcfg.eps,
                            weight_decay=tcfg.weight_decay)
    if tcfg.grad_clip > 0 and not tcfg.clip_per_microbatch:
        optimizer = optax.chain(optax.clip_by_global_norm(tcfg.grad_clip), optimizer)
    optimizer = optax.flatten(optimizer) if tcfg.flat_optimizer else optimizer
    if tcfg.encoder_lr_scale != 1.0 and tcfg.train_encoders:
        optimizer = optax.chain(optimizer, optax.masked(optax.scale(tcfg.encoder_lr_scale), _encoder_mask))
    return optimizer


def _encoder_mask(params: dict) -> dict:
    """True on the leaves of the encoder modules (of the trainable tree: the trained encoders)."""
    return {k: jax.tree_util.tree_map(lambda _: k in ENCODERS, v) for k, v in params.items()}
