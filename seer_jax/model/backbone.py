"""GPT-2 style backbone without token or position embeddings.

Inputs enter as embeddings; dropout (0.1) on them, pre-LN blocks with gelu-tanh and dropout on the
attention probabilities (`attn_dropout_rate`), the attention output and the MLP output, then `ln_f`. Only the Seer mask is in
force (the reference registers GPT-2's causal buffer but never applies it). Weights start as Hugging
Face's GPT-2 init: N(0, 0.02), and N(0, 0.02 / sqrt(2 * layers)) for the two output projections.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import linen as nn

from seer_jax.model.layers import Block


class GPT2Backbone(nn.Module):
    num_layers: int = 24
    num_heads: int = 12
    dropout_rate: float = 0.1
    attn_dropout_rate: float = 0.1
    impl: str = "xla"
    dtype: jnp.dtype = jnp.float32
    remat: bool = False  # recompute each block in the backward pass

    @nn.compact
    def __call__(self, x, mask, deterministic: bool = True):
        """x (B, L, D), mask bool (L, L) or (B, 1, L, L), True = may attend -> (B, L, D)."""
        x = nn.Dropout(self.dropout_rate)(x.astype(self.dtype), deterministic=deterministic)
        init = nn.initializers.normal(0.02)
        proj_init = nn.initializers.normal(0.02 / np.sqrt(2 * self.num_layers))
        block = nn.remat(Block, static_argnums=(3,)) if self.remat else Block  # 3: `deterministic`
        for i in range(self.num_layers):
            x = block(self.num_heads, 4, "gelu_tanh", ln_eps=1e-5, dropout_rate=self.dropout_rate,
                      attn_dropout_rate=self.attn_dropout_rate, impl=self.impl, kernel_init=init, proj_init=proj_init,
                      dtype=self.dtype, name=f"h_{i}")(x, mask, deterministic)
        return nn.LayerNorm(epsilon=1e-5, dtype=self.dtype, name="ln_f")(x)
