"""MAE ViT encoder (ViT-B/16 in the paper presets), run frozen.

Patch embedding (conv p x p, stride p, computed as a matmul: `PatchEmbed`) + fixed 2-D sin-cos positions, a prepended [CLS] (its position is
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


class PatchEmbed(nn.Module):
    """The p x p, stride-p convolution as the matmul it is: patches (N, P, p p 3) @ kernel (p p 3, width).

    The parameters are `nn.Conv`'s (kernel (p, p, 3, width), HWIO, and bias) with its initialisers, so trees
    and conversions are unchanged. XLA's CPU backend runs the strided convolution's gradient inside a
    loop (the train step's micro-batch scan) tens of times slower than this matmul."""

    width: int
    patch_size: int
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, images):
        """images (N, H, W, C) -> (N, (H/p)(W/p), width), patches in row-major order."""
        n, h, w, c = images.shape
        p = self.patch_size
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (p, p, c, self.width))
        bias = self.param("bias", nn.initializers.zeros, (self.width,))
        x = images.reshape(n, h // p, p, w // p, p, c).transpose(0, 1, 3, 2, 4, 5).reshape(n, -1, p * p * c)
        return x.astype(self.dtype) @ kernel.reshape(p * p * c, self.width).astype(self.dtype) + bias.astype(self.dtype)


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
        x = PatchEmbed(self.width, self.patch_size, self.dtype, name="patch_embed")(images.astype(self.dtype))
        grid = h // self.patch_size
        x = x + jnp.asarray(sincos_2d(self.width, grid), self.dtype)
        cls = self.param("cls_token", nn.initializers.normal(0.02), (1, 1, self.width))
        x = jnp.concatenate([jnp.broadcast_to(cls.astype(self.dtype), (n, 1, self.width)), x], axis=1)
        for i in range(self.depth):
            x = Block(self.num_heads, self.mlp_ratio, self.activation, ln_eps=1e-6, impl=self.impl,
                      dtype=self.dtype, dot_general=fp8_dot_general if self.fp8 else None, name=f"blocks_{i}")(x)
        return nn.LayerNorm(epsilon=1e-6, dtype=self.dtype, name="norm")(x)
