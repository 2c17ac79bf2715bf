"""Execution modes (reference section 6): what a robot executes from the predicted action chunks.

Either the first action of the newest chunk (CALVIN), or exponential temporal ensembling (LIBERO, real
robot): at step t every chunk predicted at t - i (i < A) covers t; they are averaged with weights exp(-k j),
j = 0 for the oldest, normalised (k = `ensembling_temp`). The arm and the gripper probability are averaged;
the gripper command is +1 (open) when p > 0.5, else -1.
"""

from __future__ import annotations

from typing import Mapping

import jax
import jax.numpy as jnp

from seer_jax.policy.normalization import denormalize_arm

ACTION_NAMES = ("dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper")


def ensemble(chunks: jax.Array, valid: jax.Array, temp: float) -> jax.Array:
    """Temporal ensembling. chunks (N, A, A, C): row r is the chunk predicted r steps ago (r = 0 newest);
    valid (N, A) marks the rows predicted in this episode. The action for now is row r's entry r; the valid
    ones are weighted exp(-temp j), j = 0 for the oldest, normalised. Returns (N, C)."""
    a = chunks.shape[1]
    covering = chunks[:, jnp.arange(a), jnp.arange(a)]  # (N, A, C)
    valid = valid.astype(jnp.float32)
    older = jnp.flip(jnp.cumsum(jnp.flip(valid, 1), axis=1), 1) - valid  # valid predictions older than row r
    w = jnp.exp(-temp * older) * valid
    w = w / jnp.sum(w, axis=1, keepdims=True)
    return jnp.sum(w[..., None] * covering, axis=1)


def gripper_command(prob: jax.Array) -> jax.Array:
    """Open probability -> +1 (open) when p > 0.5, else -1 (close)."""
    return jnp.where(prob > 0.5, 1.0, -1.0).astype(jnp.float32)


def to_command(action: jax.Array, norm: Mapping[str, jax.Array]) -> jax.Array:
    """(..., 7) normalised arm + gripper probability -> executed command (..., 7), named by `ACTION_NAMES`."""
    return jnp.concatenate([denormalize_arm(action[..., :6], norm), gripper_command(action[..., 6:7])], axis=-1)
