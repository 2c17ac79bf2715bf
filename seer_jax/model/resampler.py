"""Perceiver resampler (Flamingo style): condenses each image's patch tokens into Q latents.

Per layer: PerceiverAttention (separate LayerNorms on media and latents; queries from the latents; keys
and values from media and latents together; bias-free projections; scale 1/sqrt(dim_head)) and a
bias-free GELU feed-forward, both residual on the latents; a final LayerNorm. One resampler serves both
camera views. Latents are initialised N(0, 1), as the reference.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import linen as nn

from seer_jax.model.layers import Mlp, attention, xavier


class PerceiverAttention(nn.Module):
    heads: int = 8
    dim_head: int = 64
    impl: str = "xla"
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, media, latents):
        n, q_len, dim = latents.shape
        inner = self.heads * self.dim_head
        media = nn.LayerNorm(epsilon=1e-5, dtype=self.dtype, name="norm_media")(media)
        latents = nn.LayerNorm(epsilon=1e-5, dtype=self.dtype, name="norm_latents")(latents)
        dense = lambda f, name: nn.Dense(f, use_bias=False, kernel_init=xavier, dtype=self.dtype, name=name)
        q = dense(inner, "to_q")(latents)
        k, v = jnp.split(dense(2 * inner, "to_kv")(jnp.concatenate([media, latents], axis=1)), 2, axis=-1)
        split = lambda t: t.reshape(n, t.shape[1], self.heads, self.dim_head)
        out = attention(split(q), split(k), split(v), impl=self.impl)
        return dense(dim, "to_out")(out.reshape(n, q_len, inner))


class PerceiverResampler(nn.Module):
    num_latents: int = 6  # Q
    depth: int = 3
    heads: int = 8
    dim_head: int = 64
    ff_mult: int = 4
    impl: str = "xla"
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, media):
        """media (N, P, dim) patch tokens -> (N, Q, dim)."""
        n, _, dim = media.shape
        latents = self.param("latents", jax.nn.initializers.normal(1.0), (self.num_latents, dim))
        x = jnp.broadcast_to(latents.astype(self.dtype), (n, self.num_latents, dim))
        media = media.astype(self.dtype)
        for i in range(self.depth):
            x = x + PerceiverAttention(self.heads, self.dim_head, self.impl, self.dtype, name=f"attn_{i}")(media, x)
            h = nn.LayerNorm(epsilon=1e-5, dtype=self.dtype, name=f"ff_norm_{i}")(x)
            x = x + Mlp(self.ff_mult * dim, "gelu", use_bias=False, dtype=self.dtype, name=f"ff_{i}")(h)
        return nn.LayerNorm(epsilon=1e-5, dtype=self.dtype, name="norm")(x)
