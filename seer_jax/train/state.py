"""The train state: trainable and frozen parameter halves, optimizer state, step, RNG key data.

It is a pytree, sharded by `seer_jax.parallel`'s FSDP rule (the optimizer moments have the params' shapes
and so the params' layout). In a checkpoint it is split into the `params` item (both halves merged: the
full Seer tree) and the `train_state` item (`opt_state`, `step`, `rng`).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import flax
import jax
import jax.numpy as jnp
import optax

from seer_jax import parallel
from seer_jax.config import Config, ModelConfig
from seer_jax.model.seer import init_params, split_frozen


@flax.struct.dataclass
class TrainState:
    step: jax.Array  # int32 (): optimizer steps taken
    params: Any  # the trainable half (fp32 master weights)
    frozen: Any  # the encoders not in train.train_encoders
    opt_state: Any  # optax state of `params` only
    rng: jax.Array  # uint32 key data of the run's base key

    def full_params(self) -> dict:
        return {**self.params, **self.frozen}

    def checkpoint_items(self) -> tuple[dict, dict]:
        """(params item, train_state item) for `seer_jax.checkpoint`."""
        return self.full_params(), {"opt_state": self.opt_state, "step": self.step, "rng": self.rng}


def training_model_config(cfg: Config) -> ModelConfig:
    """The model config the train step runs: `train.precision` sets the compute dtype of the trainable path
    ("bf16": bfloat16 compute on fp32 master weights; "fp32": float32). The frozen MAE keeps
    `model.vision_dtype` (bf16 in the Seer presets, as the reference; set it to float32 for all-fp32)."""
    dtype = "bfloat16" if cfg.train.precision == "bf16" else "float32"
    return replace(cfg.model, compute_dtype=dtype)


def state_from_params(params: dict, optimizer: optax.GradientTransformation, cfg: Config, step: int = 0) -> TrainState:
    trainable, frozen = split_frozen(params, cfg.train.frozen_encoders)
    return TrainState(step=jnp.asarray(step, jnp.int32), params=trainable, frozen=frozen,
                      opt_state=optimizer.init(trainable), rng=jax.random.key_data(jax.random.key(cfg.train.seed)))


def abstract_state(cfg: Config, optimizer: optax.GradientTransformation) -> TrainState:
    """The state's structure as ShapeDtypeStructs, computing nothing."""
    return jax.eval_shape(lambda k: state_from_params(init_params(cfg.model, k), optimizer, cfg), jax.random.key(0))


def state_shardings(abstract: TrainState, mesh, min_size: int = parallel.MIN_SHARD_SIZE) -> TrainState:
    """The FSDP rule over the whole state (params, frozen, optimizer moments; scalars replicated)."""
    return parallel.shardings_for(abstract, mesh, min_size)


def fresh_params(cfg: Config, shardings: TrainState) -> dict:
    """Random params from `train.seed`, created in place with the state's parameter shardings."""
    key = jax.random.key(cfg.train.seed)
    return jax.jit(lambda: init_params(cfg.model, key), out_shardings={**shardings.params, **shardings.frozen})()


def init_state(cfg: Config, optimizer: optax.GradientTransformation, shardings: TrainState,
               params: dict | None = None) -> TrainState:
    """A fresh state placed by `shardings`: random params from `train.seed`, or the given `params`."""
    params = fresh_params(cfg, shardings) if params is None else params
    params = jax.device_put(params, {**shardings.params, **shardings.frozen})
    return jax.jit(lambda p: state_from_params(p, optimizer, cfg), out_shardings=shardings, donate_argnums=0)(params)


def state_from_checkpoint(params: dict, train_state: dict, cfg: Config) -> TrainState:
    """Rebuild a state from a checkpoint's `params` and `train_state` items."""
    trainable, frozen = split_frozen(params, cfg.train.frozen_encoders)
    return TrainState(step=train_state["step"], params=trainable, frozen=frozen,
                      opt_state=train_state["opt_state"], rng=train_state["rng"])
