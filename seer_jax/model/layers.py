"""Building blocks shared by every transformer in Seer: pre-LN block, attention, fixed sin-cos positions.

The MAE ViT, the CLIP text tower, the GPT-2 backbone and the foresight decoder are all stacks of the same
pre-LN block, x += Attn(LN1 x); x += MLP(LN2 x), differing only in activation, LayerNorm eps, dropout,
initialisation and mask. Fused q|k|v projections keep the PyTorch channel order (q, k, v; heads major),
so weights convert by transposition alone.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import linen as nn

Initializer = Callable[..., jax.Array]

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "gelu": lambda x: jax.nn.gelu(x, approximate=False),  # MAE / timm / perceiver: exact erf GELU
    "gelu_tanh": lambda x: jax.nn.gelu(x, approximate=True),  # GPT-2 "gelu_new"
    "quick_gelu": lambda x: x * jax.nn.sigmoid(1.702 * x),  # CLIP
}

xavier = nn.initializers.xavier_uniform()
zeros = nn.initializers.zeros

E4M3_MAX = float(jnp.finfo(jnp.float8_e4m3fn).max)  # 448


def fp8_round_trip(x: jax.Array) -> jax.Array:
    """`x` quantised to float8_e4m3fn under one dynamic scale (its absolute maximum maps to 448) and
    dequantised back to x's dtype. Fed to a matmul, this is the pattern XLA's GPU GEMM rewriter is meant to
    turn into an FP8 cuBLASLt matmul on Hopper; whether it does on a given jax/XLA is what
    `experiments/gpu/fp8_gemms.py` checks (`experiments/results/perf.md`). The scale is rounded to x's dtype
    first, so quantising and dequantising use the same value."""
    amax = jnp.max(jnp.abs(x)).astype(jnp.float32)
    scale = jnp.where(amax > 0, amax / E4M3_MAX, 1.0).astype(x.dtype)
    q = jnp.clip(x.astype(jnp.float32) / scale.astype(jnp.float32), -E4M3_MAX, E4M3_MAX).astype(jnp.float8_e4m3fn)
    return q.astype(x.dtype) * scale


def fp8_dot_general(lhs, rhs, dimension_numbers, precision=None, preferred_element_type=None):
    """`jax.lax.dot_general` with both operands through `fp8_round_trip` (a per-tensor scale each)."""
    return jax.lax.dot_general(fp8_round_trip(lhs), fp8_round_trip(rhs), dimension_numbers, precision,
                               preferred_element_type=preferred_element_type)


def attention(q, k, v, mask=None, *, impl: str = "xla", dropout_rate: float = 0.0, dropout_rng=None):
    """Scaled dot-product attention. q (B, T, H, d), k/v (B, S, H, d), mask bool broadcastable to (B, H, T, S).

    With dropout on the probabilities (GPT-2 training) the scores are formed explicitly; otherwise
    `jax.nn.dot_product_attention` runs, which can use cuDNN's fused kernel (`impl="cudnn"`).
    """
    if dropout_rate > 0.0 and dropout_rng is not None:
        scale = 1.0 / np.sqrt(q.shape[-1])
        scores = jnp.einsum("bthd,bshd->bhts", q, k, preferred_element_type=jnp.float32) * scale
        if mask is not None:
            scores = jnp.where(mask, scores, jnp.finfo(jnp.float32).min)
        probs = jax.nn.softmax(scores, axis=-1)
        keep = jax.random.bernoulli(dropout_rng, 1.0 - dropout_rate, probs.shape)
        probs = jnp.where(keep, probs / (1.0 - dropout_rate), 0.0).astype(v.dtype)
        return jnp.einsum("bhts,bshd->bthd", probs, v)
    if impl == "cudnn" and q.dtype not in (jnp.bfloat16, jnp.float16):
        impl = "xla"  # cuDNN's fused kernel takes half precision only (the fp32 CLIP tower stays on XLA)
    if impl == "cudnn":
        return even_length_attention(q, k, v, mask)
    return jax.nn.dot_product_attention(q, k, v, mask=mask, implementation=impl)


def even_length_attention(q, k, v, mask=None, *, implementation: str = "cudnn"):
    """`jax.nn.dot_product_attention` at even sequence lengths, equal to it at any length.

    Through cuDNN, JAX (0.10, 0.11) refuses to differentiate attention with an odd T or S: it always hands
    the kernel a placeholder bias, and cuDNN's biased backward needs even lengths. Seer has odd ones (the
    foresight decoder's No + P = 205 tokens). An odd length is padded by one: the padded key is hidden
    (by `key_value_seq_lengths`, or a False column of the mask), the padded query row is dropped.
    """
    b, t, h, _ = q.shape
    s = k.shape[1]
    pt, ps = t % 2, s % 2
    if mask is not None:
        mask = jnp.broadcast_to(mask, (b, h, t, s))
    if not (pt or ps):
        return jax.nn.dot_product_attention(q, k, v, mask=mask, implementation=implementation)
    q = jnp.pad(q, ((0, 0), (0, pt), (0, 0), (0, 0)))
    k, v = (jnp.pad(x, ((0, 0), (0, ps), (0, 0), (0, 0))) for x in (k, v))
    kv_lengths = None
    if mask is None:
        kv_lengths = jnp.full((b,), s, jnp.int32)
    else:  # the padded key masked out; the padded query row repeats the last one (never fully masked)
        mask = jnp.pad(jnp.pad(mask, ((0, 0), (0, 0), (0, 0), (0, ps))), ((0, 0), (0, 0), (0, pt), (0, 0)),
                       mode="edge")
    out = jax.nn.dot_product_attention(q, k, v, mask=mask, key_value_seq_lengths=kv_lengths,
                                       implementation=implementation)
    return out[:, :t]


class SelfAttention(nn.Module):
    """Multi-head self-attention with a fused q|k|v projection (`qkv`) and an output projection (`proj`)."""

    num_heads: int
    use_bias: bool = True
    dropout_rate: float = 0.0  # on the attention probabilities
    impl: str = "xla"
    kernel_init: Initializer = xavier
    proj_init: Initializer = xavier
    dtype: jnp.dtype = jnp.float32
    dot_general: Callable | None = None  # of the projections; None: jax.lax.dot_general

    @nn.compact
    def __call__(self, x, mask=None, deterministic: bool = True):
        b, t, width = x.shape
        head_dim = width // self.num_heads
        qkv = nn.Dense(3 * width, use_bias=self.use_bias, kernel_init=self.kernel_init, dtype=self.dtype,
                       dot_general=self.dot_general, name="qkv")(x)
        q, k, v = jnp.split(qkv.reshape(b, t, 3, self.num_heads, head_dim), 3, axis=2)
        rng = None if deterministic or self.dropout_rate == 0.0 else self.make_rng("dropout")
        out = attention(q[:, :, 0], k[:, :, 0], v[:, :, 0], mask, impl=self.impl,
                        dropout_rate=self.dropout_rate, dropout_rng=rng)
        return nn.Dense(width, use_bias=self.use_bias, kernel_init=self.proj_init, dtype=self.dtype,
                        dot_general=self.dot_general, name="proj")(out.reshape(b, t, width))


class Mlp(nn.Module):
    hidden_dim: int
    activation: str = "gelu"
    use_bias: bool = True
    kernel_init: Initializer = xavier
    proj_init: Initializer = xavier
    dtype: jnp.dtype = jnp.float32
    dot_general: Callable | None = None

    @nn.compact
    def __call__(self, x):
        h = nn.Dense(self.hidden_dim, use_bias=self.use_bias, kernel_init=self.kernel_init, dtype=self.dtype,
                     dot_general=self.dot_general, name="fc1")(x)
        h = ACTIVATIONS[self.activation](h)
        return nn.Dense(x.shape[-1], use_bias=self.use_bias, kernel_init=self.proj_init, dtype=self.dtype,
                        dot_general=self.dot_general, name="fc2")(h)


class Block(nn.Module):
    """Pre-LN transformer block: x += Drop(Attn(LN1 x)); x += Drop(MLP(LN2 x))."""

    num_heads: int
    mlp_ratio: int = 4
    activation: str = "gelu"
    ln_eps: float = 1e-5
    dropout_rate: float = 0.0  # GPT-2: attention output and MLP output
    attn_dropout_rate: float = 0.0  # GPT-2: attention probabilities
    impl: str = "xla"
    kernel_init: Initializer = xavier
    proj_init: Initializer = xavier
    dtype: jnp.dtype = jnp.float32
    dot_general: Callable | None = None  # of every projection (attention and MLP); None: jax.lax.dot_general

    @nn.compact
    def __call__(self, x, mask=None, deterministic: bool = True):
        drop = nn.Dropout(self.dropout_rate)
        h = nn.LayerNorm(epsilon=self.ln_eps, dtype=self.dtype, name="norm1")(x)
        h = SelfAttention(self.num_heads, dropout_rate=self.attn_dropout_rate, impl=self.impl,
                          kernel_init=self.kernel_init, proj_init=self.proj_init, dtype=self.dtype,
                          dot_general=self.dot_general, name="attn")(h, mask, deterministic)
        x = x + drop(h, deterministic=deterministic)
        h = nn.LayerNorm(epsilon=self.ln_eps, dtype=self.dtype, name="norm2")(x)
        h = Mlp(self.mlp_ratio * x.shape[-1], self.activation, kernel_init=self.kernel_init,
                proj_init=self.proj_init, dtype=self.dtype, dot_general=self.dot_general, name="mlp")(h)
        return x + drop(h, deterministic=deterministic)


def sincos_1d(embed_dim: int, pos: np.ndarray) -> np.ndarray:
    """[sin(p w), cos(p w)] with w_k = 10000^(-k / (E/2)), k < E/2. Float64, as MAE."""
    omega = 1.0 / 10000 ** (np.arange(embed_dim // 2, dtype=np.float64) / (embed_dim / 2.0))
    out = np.einsum("m,d->md", pos.reshape(-1).astype(np.float64), omega)
    return np.concatenate([np.sin(out), np.cos(out)], axis=1)


def sincos_2d(embed_dim: int, grid_size: int) -> np.ndarray:
    """MAE's fixed 2-D sin-cos table (grid_size**2, E): first E/2 channels the column, last E/2 the row.

    Tokens are in row-major (row, col) order. Returned as float32.
    """
    if embed_dim % 4:
        raise ValueError(f"sin-cos position embedding needs a width divisible by 4, got {embed_dim}")
    rows, cols = np.meshgrid(np.arange(grid_size), np.arange(grid_size), indexing="ij")
    emb = np.concatenate([sincos_1d(embed_dim // 2, cols), sincos_1d(embed_dim // 2, rows)], axis=1)
    return emb.astype(np.float32)
