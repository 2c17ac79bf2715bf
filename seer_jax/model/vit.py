"""MAE ViT encoder (ViT-B/16 in the paper presets), run frozen.

Patch embedding (conv p x p, stride p) + fixed 2-D sin-cos positions, a prepended [CLS] (its position is
the zero row), pre-LN blocks with exact GELU (`activation="gelu_tanh"`: its tanh approximation, for
`model.vision_gelu`) and LayerNorm eps 1e-6, then the final LayerNorm. Output (N, 1 + P, width): the
[CLS] and the P patch tokens after the final norm. The reference's random patch shuffle at mask ratio 0
is skipped (only the permutation-invariant resampler reads the patches).

`fp8=True` runs the blocks' projections (q|k|v, output, both MLP layers: about 95 % of its FLOPs at 224 px)
through `layers.fp8_dot_general`: both operands rounded to float8_e4m3fn under per-tensor dynamic scales.
The patch embedding, LayerNorms, attention scores and sums stay in `dtype`. The encoder is frozen, so no
gradient passes through the rounding.
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import linen as nn

from seer_jax.model.layers import Block, fp8_dot_general, sincos_2d


class MAEViT(nn.Module):
    patch_size: int = 16
    width: int = 768
    depth: int = 12
    num_heads: int = 12
    mlp_ratio: int = 4
    impl: str = "xla"
    dtype: jnp.dtype = jnp.float32
    fp8: bool = False
    activation: str = "gelu"  # a layers.ACTIVATIONS name: exact GELU, or "gelu_tanh" (model.vision_gelu)

    @nn.compact
    def __call__(self, images):
        """images (N, H, W, 3), normalised pixels -> (N, 1 + (H/p)(W/p), width)."""
        n, h, w, _ = images.shape
        if h != w or h % self.patch_size:
            raise ValueError(f"MAEViT expects square images divisible by {self.patch_size}, got {h}x{w}")
        x = nn.Conv(self.width, (self.patch_size, self.patch_size), strides=self.patch_size, padding="VALID",
                    dtype=self.dtype, name="patch_embed")(images.astype(self.dtype))
        grid = h // self.patch_size
        x = x.reshape(n, grid * grid, self.width) + jnp.asarray(sincos_2d(self.width, grid), self.dtype)
        cls = self.param("cls_token", nn.initializers.normal(0.02), (1, 1, self.width))
        x = jnp.concatenate([jnp.broadcast_to(cls.astype(self.dtype), (n, 1, self.width)), x], axis=1)
        for i in range(self.depth):
            x = Block(self.num_heads, self.mlp_ratio, self.activation, ln_eps=1e-6, impl=self.impl,
                      dtype=self.dtype, dot_general=fp8_dot_general if self.fp8 else None, name=f"blocks_{i}")(x)
        return nn.LayerNorm(epsilon=1e-6, dtype=self.dtype, name="norm")(x)
