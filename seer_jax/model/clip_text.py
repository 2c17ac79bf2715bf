"""CLIP text encoder (the ViT-B/32 text tower), run frozen.

Token + positional embedding, causal pre-LN blocks with QuickGELU (LayerNorm eps 1e-5), `ln_final`, the
feature at the EOT position (the largest token id), times `text_projection`. The result is CLIP's
unnormalised 512-d text feature, which Seer projects to D.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import linen as nn

from seer_jax.model.layers import Block


class CLIPTextEncoder(nn.Module):
    vocab_size: int = 49408
    context_length: int = 77
    width: int = 512
    depth: int = 12
    num_heads: int = 8
    embed_dim: int = 512
    impl: str = "xla"
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, token_ids):
        """token_ids (B, context_length) int -> (B, embed_dim)."""
        if token_ids.ndim != 2 or token_ids.shape[1] != self.context_length:
            raise ValueError(f"CLIP text expects token ids (B, {self.context_length}), got {token_ids.shape}")
        x = nn.Embed(self.vocab_size, self.width, embedding_init=nn.initializers.normal(0.02),
                     name="token_embedding")(token_ids)
        pos = self.param("positional_embedding", nn.initializers.normal(0.01), (self.context_length, self.width))
        x = (x + pos).astype(self.dtype)
        causal = jnp.asarray(np.tril(np.ones((self.context_length, self.context_length), bool)))
        init = nn.initializers.normal(0.02)
        for i in range(self.depth):
            x = Block(self.num_heads, 4, "quick_gelu", ln_eps=1e-5, impl=self.impl, kernel_init=init,
                      proj_init=init, dtype=self.dtype, name=f"resblocks_{i}")(x, causal)
        x = nn.LayerNorm(epsilon=1e-5, dtype=self.dtype, name="ln_final")(x)
        eot = x[jnp.arange(x.shape[0]), jnp.argmax(token_ids, axis=-1)]
        proj = self.param("text_projection", nn.initializers.normal(self.width**-0.5), (self.width, self.embed_dim))
        return eot.astype(jnp.float32) @ proj
