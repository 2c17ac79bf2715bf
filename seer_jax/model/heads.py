"""Readout heads: the action decoder on [INV] outputs and the foresight (image) decoder on [FRS] outputs."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import linen as nn

from seer_jax.model.layers import Block, sincos_2d, xavier


class ActionDecoder(nn.Module):
    """(..., D) -> arm (..., 6) in [-1, 1] (tanh) and gripper logits (..., 1) (sigmoid gives the probability).

    Linear(D, D/2) -> ReLU -> Linear(D/2, D/2) -> ReLU, then the arm and gripper heads.
    """

    @nn.compact
    def __call__(self, x):
        hidden = x.shape[-1] // 2
        h = nn.relu(nn.Dense(hidden, kernel_init=xavier, name="fc1")(x))
        h = nn.relu(nn.Dense(hidden, kernel_init=xavier, name="fc2")(h))
        arm = jnp.tanh(nn.Dense(6, kernel_init=xavier, name="arm")(h))
        gripper_logits = nn.Dense(1, kernel_init=xavier, name="gripper")(h)
        return arm, gripper_logits


def foresight_positions(width: int, num_frs: int, num_patches: int) -> jax.Array:
    """Fixed positions (No + P, width): the sqrt(No) grid of [FRS] tokens, then the sqrt(P) patch grid."""
    return jnp.concatenate([jnp.asarray(sincos_2d(width, math.isqrt(num_frs))),
                            jnp.asarray(sincos_2d(width, math.isqrt(num_patches)))], axis=0)


class ForesightDecoder(nn.Module):
    """MAE-decoder style foresight head: [FRS] outputs of one view -> its future frame's P patches.

    Projector, P learned mask tokens, fixed sin-cos positions, `depth` bidirectional blocks (exact GELU,
    LayerNorm eps 1e-5, no dropout), the last P tokens -> LayerNorm -> Linear(D, 3 p^2).
    """

    num_patches: int
    patch_dim: int
    depth: int = 2
    num_heads: int = 16
    mlp_ratio: int = 4
    impl: str = "xla"
    dtype: jnp.dtype = jnp.float32
    remat: bool = False  # recompute each block in the backward pass

    @nn.compact
    def __call__(self, frs):
        """frs (N, No, D) -> (N, P, patch_dim)."""
        n, num_frs, width = frs.shape
        x = nn.Dense(width, kernel_init=xavier, dtype=self.dtype, name="obs_pred_projector")(frs)
        mask_token = self.param("mask_token", nn.initializers.normal(0.02), (1, 1, width))
        x = jnp.concatenate([x, jnp.broadcast_to(mask_token.astype(x.dtype), (n, self.num_patches, width))], axis=1)
        x = x + foresight_positions(width, num_frs, self.num_patches).astype(x.dtype)
        block = nn.remat(Block) if self.remat else Block
        for i in range(self.depth):
            x = block(self.num_heads, self.mlp_ratio, "gelu", ln_eps=1e-5, impl=self.impl, dtype=self.dtype,
                      name=f"blocks_{i}")(x)
        x = nn.LayerNorm(epsilon=1e-5, dtype=self.dtype, name="norm")(x[:, num_frs:])
        return nn.Dense(self.patch_dim, kernel_init=xavier, dtype=self.dtype, name="pred")(x).astype(jnp.float32)
