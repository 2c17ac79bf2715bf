"""The jit-compiled train and eval steps.

A step takes the state and a global batch whose arrays are shaped (accum, micro, ...) and sharded on the
micro-batch axis over ("data", "fsdp") (`seer_jax.train.data` builds it). It scans over the `accum`
micro-batches, differentiating the loss only with respect to the trainable half of the parameters, so no
backward pass runs through the frozen encoders, averages the gradients, clips (once, on the effective-batch
gradient, or after every micro-batch with `train.clip_per_microbatch`, as the reference) and applies AdamW.

Randomness is a function of (run key, step): step key = fold_in(key, step), micro-batch i takes
fold_in(step key, i) and splits it into the dropout key and the pretraining [FRS]-drop mask key. So a
resumed run draws exactly what an uninterrupted one does.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import optax
from jax.sharding import NamedSharding, PartitionSpec as P

from seer_jax import parallel
from seer_jax.config import Config
from seer_contract.batch import CLIP_FRAMES, FEATURES, FORESIGHT, FRAMES, windows_per_clip
from seer_jax.losses import foresight_frames, model_inputs, seer_loss
from seer_jax.model.attention_mask import mask_for
from seer_jax.model.seer import Seer, clip_normalize
from seer_jax.train import diagnostics
from seer_jax.train.optimizer import lr_schedule
from seer_jax.train.state import TrainState, training_model_config

def global_norm(tree) -> jax.Array:
    return jnp.sqrt(sum(jnp.sum(jnp.square(x.astype(jnp.float32))) for x in jax.tree.leaves(tree)))


MODEL_KEYS = ("frame_mask", "state", "actions", "action_mask", "text_tokens")
# Frozen-feature mode: precomputed MAE features (B, K, 2, 1 + P, width) replace the encoder's forward pass,
# and the foresight targets come from `foresight_frames` (the feature batches) or, when the batch also holds
# pixels, from "frames" (`seer_contract.batch`). A clip batch's "clip_frames" are encoded once per clip frame
# and each window's features and targets taken from its clip.
IMAGE_KEYS = (FRAMES, CLIP_FRAMES, FEATURES, FORESIGHT)


def model_keys(batch) -> tuple[str, ...]:
    """The batch keys a step reads: pixels ("frames" or "clip_frames"), or features with their foresight
    targets."""
    if FRAMES not in batch and CLIP_FRAMES not in batch and not (FEATURES in batch and FORESIGHT in batch):
        raise ValueError(f"a batch needs {FRAMES!r}, {CLIP_FRAMES!r}, or {FEATURES!r} and {FORESIGHT!r}; it has "
                         f"{sorted(batch)}")
    return MODEL_KEYS + tuple(k for k in IMAGE_KEYS if k in batch)


def _forward(model: Seer, params, micro, mask, train: bool, key, foresight: bool):
    feats = micro.get(FEATURES)
    if CLIP_FRAMES in micro:
        feats = model.apply({"params": params}, clip_normalize(micro[CLIP_FRAMES]), windows_per_clip(micro),
                            method=Seer.clip_vision_features)
    if feats is None:
        images, state = model_inputs(micro, model.cfg)
    else:
        images, state = None, micro["state"][:, :model.cfg.seq_len]
    rngs = {"dropout": key} if train else {}
    return model.apply({"params": params}, images, state, vision_features=feats, text_tokens=micro["text_tokens"],
                       mask=mask,
                       deterministic=not train, foresight=foresight, rngs=rngs)


def make_loss_fn(cfg: Config, mesh) -> Callable:
    """loss(trainable, frozen, micro, key, train) -> (total, terms) for one micro-batch."""
    mcfg = training_model_config(cfg)
    model = Seer(mcfg)
    tcfg = cfg.train
    foresight = tcfg.loss_image
    batch_spec = NamedSharding(mesh, P(parallel.BATCH_AXES))

    def loss(trainable, frozen, micro, key, train: bool):
        micro = {k: jax.lax.with_sharding_constraint(micro[k], batch_spec) for k in model_keys(micro)}
        dropout_key, mask_key = jax.random.split(key)
        mask = mask_for(mcfg, tcfg.phase, train, mask_key)
        out = _forward(model, {**trainable, **frozen}, micro, mask, train, dropout_key, foresight)
        return seer_loss(out, micro, mcfg, tcfg, cfg.data.future_steps, cfg.data.pad_mask)

    return loss


def batch_shardings(mesh) -> NamedSharding:
    """Sharding of every (accum, micro, ...) batch array."""
    return parallel.batch_sharding(mesh, batch_axis=1)


def make_train_step(cfg: Config, mesh, optimizer: optax.GradientTransformation, shardings: TrainState):
    """jit(step)(state, batch) -> (state, metrics); the state's buffers are donated."""
    tcfg = cfg.train
    loss = make_loss_fn(cfg, mesh)
    grad_fn = jax.value_and_grad(lambda p, f, m, k: loss(p, f, m, k, True), has_aux=True)
    schedule = lr_schedule(tcfg)
    clip_each = tcfg.clip_per_microbatch and tcfg.grad_clip > 0

    def clip(tree):
        norm = global_norm(tree)
        scale = jnp.minimum(1.0, tcfg.grad_clip / jnp.maximum(norm, 1e-30))
        return jax.tree.map(lambda g: g * scale, tree)

    def step(state: TrainState, batch: dict):
        accum = batch["actions"].shape[0]
        step_key = jax.random.fold_in(jax.random.wrap_key_data(state.rng), state.step)

        def micro_step(carry, xs):
            grads, i = carry
            (_, terms), g = grad_fn(state.params, state.frozen, xs, jax.random.fold_in(step_key, i))
            grads = jax.tree.map(lambda a, b: a + b / accum, grads, g)
            if clip_each:  # the reference clips the partially accumulated gradient after every backward
                grads = clip(grads)
            return (grads, i + 1), terms

        zeros = jax.tree.map(jnp.zeros_like, state.params)
        (grads, _), terms = jax.lax.scan(micro_step, (zeros, jnp.zeros((), jnp.int32)),
                                         {k: batch[k] for k in model_keys(batch)})
        grad_norm = global_norm(grads)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        metrics = {k: v.mean() for k, v in terms.items()}
        metrics.update(grad_norm=grad_norm, lr=schedule(state.step))
        new = state.replace(step=state.step + 1, params=params, opt_state=opt_state)
        return new, metrics

    return jax.jit(step, in_shardings=(shardings, batch_shardings(mesh)),
                   out_shardings=(shardings, parallel.replicated(mesh)), donate_argnums=(0,))


def make_eval_step(cfg: Config, mesh, shardings: TrainState, decision_steps: int = diagnostics.DECISION_STEPS):
    """jit(eval)(state, batch) -> mean loss terms, deterministic (no dropout, no random mask).

    A batch with the decision-step keys (`seer_jax.train.diagnostics`) also gives the summed arm losses at
    the decision steps with the right and a wrong instruction (`diagnostics.SUMS`; a second forward pass).
    """
    mcfg = training_model_config(cfg)
    model, tcfg = Seer(mcfg), cfg.train
    mask = mask_for(mcfg, tcfg.phase, False)
    batch_spec = NamedSharding(mesh, P(parallel.BATCH_AXES))

    def one(params, micro):
        micro = {k: jax.lax.with_sharding_constraint(v, batch_spec) for k, v in micro.items()}
        out = _forward(model, params, micro, mask, False, None, tcfg.loss_image)
        terms = seer_loss(out, micro, mcfg, tcfg, cfg.data.future_steps, cfg.data.pad_mask)[1]
        if diagnostics.WRONG_TOKENS_KEY in micro:
            wrong = _forward(model, params, {**micro, "text_tokens": micro[diagnostics.WRONG_TOKENS_KEY]}, mask,
                             False, None, False)
            action_mask = micro["action_mask"] if cfg.data.pad_mask else jnp.ones_like(micro["action_mask"])
            terms.update(diagnostics.decision_sums(out["arm"], wrong["arm"], micro, action_mask, decision_steps))
        return terms

    def evaluate(state: TrainState, batch: dict):
        keys = model_keys(batch) + tuple(k for k in diagnostics.DECISION_KEYS if k in batch)
        terms = jax.lax.map(lambda m: one(state.full_params(), m), {k: batch[k] for k in keys})
        return {k: v.sum() if k in diagnostics.SUMS else v.mean() for k, v in terms.items()}

    return jax.jit(evaluate, in_shardings=(shardings, batch_shardings(mesh)), out_shardings=parallel.replicated(mesh))


def make_predict(cfg: Config, mesh, shardings: TrainState):
    """jit(predict)(state, batch) -> {"foresight" (K, 2, P, 3p^2), "targets" (K', 2, S, S, 3) uint8 frames
    t + n, and with pixels "inputs" (L, 2, S, S, 3) the window's frames} of the first sample of an
    (accum, micro, ...) batch, deterministic, replicated so that every process can read them."""
    model = Seer(training_model_config(cfg))
    mask = mask_for(model.cfg, cfg.train.phase, False)

    def predict(state: TrainState, batch: dict):
        micro = {k: batch[k][0] for k in model_keys(batch)}
        out = _forward(model, state.full_params(), micro, mask, False, None, True)
        panel = {"foresight": out["foresight"][0],
                 "targets": foresight_frames(micro, model.cfg.supervised_steps, cfg.data.future_steps)[0]}
        if FRAMES in micro:
            panel["inputs"] = micro[FRAMES][0]
        elif CLIP_FRAMES in micro:  # the first window of the first clip
            panel["inputs"] = micro[CLIP_FRAMES][0, :micro["frame_mask"].shape[1]]
        return panel

    return jax.jit(predict, in_shardings=(shardings, batch_shardings(mesh)), out_shardings=parallel.replicated(mesh))
