"""The even-length padding that lets cuDNN train Seer's odd-length attention equals plain attention.

cuDNN itself needs a GPU; the padding, the hidden key and the dropped query row are checked here through
the same `jax.nn.dot_product_attention` call on XLA, values and gradients.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from seer_jax.model.layers import even_length_attention


def _inputs(t, s, seed=0):
    kq, kk, kv, km = jax.random.split(jax.random.key(seed), 4)
    q = jax.random.normal(kq, (2, t, 4, 8))
    k = jax.random.normal(kk, (2, s, 4, 8))
    v = jax.random.normal(kv, (2, s, 4, 8))
    mask = jax.random.bernoulli(km, 0.6, (2, 1, t, s)).at[..., 0].set(True)  # no fully masked row
    return q, k, v, mask


@pytest.mark.parametrize("t,s", [(205, 205), (7, 10), (10, 7), (8, 8)])
@pytest.mark.parametrize("masked", [False, True])
def test_even_length_attention_equals_attention(t, s, masked):
    q, k, v, mask = _inputs(t, s)
    mask = mask if masked else None

    def plain(q, k, v):
        return jax.nn.dot_product_attention(q, k, v, mask=mask, implementation="xla")

    def padded(q, k, v):
        return even_length_attention(q, k, v, mask, implementation="xla")

    np.testing.assert_allclose(padded(q, k, v), plain(q, k, v), rtol=1e-5, atol=1e-5)
    assert padded(q, k, v).shape == (2, t, 4, 8)
    cot = jax.random.normal(jax.random.key(1), (2, t, 4, 8))
    g_plain = jax.grad(lambda *a: jnp.sum(plain(*a) * cot), argnums=(0, 1, 2))(q, k, v)
    g_padded = jax.grad(lambda *a: jnp.sum(padded(*a) * cot), argnums=(0, 1, 2))(q, k, v)
    for a, b in zip(g_padded, g_plain):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)



def test_cudnn_pads_odd_lengths_except_in_the_frozen_mae(monkeypatch):
    """Which lengths reach cuDNN's kernel: trainable blocks pad 5 tokens to 6 (the backward needs even
    lengths); the frozen MAE runs at 1 + 4 = 5. The kernel is stood in for by XLA's, recording its calls."""
    from seer_jax.model.layers import Block
    from seer_jax.model.vit import MAEViT

    xla_attention = jax.nn.dot_product_attention
    calls = []

    def recorded(q, k, v, *args, implementation=None, **kw):
        calls.append((implementation, q.shape[1], k.shape[1]))
        return xla_attention(q, k, v, *args, implementation="xla", **kw)

    monkeypatch.setattr(jax.nn, "dot_product_attention", recorded)
    images = jax.random.normal(jax.random.key(0), (3, 32, 32, 3))
    mae = MAEViT(16, 32, 2, 2, impl="cudnn", dtype=jnp.bfloat16)
    params = mae.init(jax.random.key(1), images)
    calls.clear()
    out = mae.apply(params, images)
    assert calls == [("cudnn", 5, 5)] * 2
    calls.clear()
    ref = MAEViT(16, 32, 2, 2, impl="xla", dtype=jnp.bfloat16).apply(params, images)
    np.testing.assert_array_equal(out, ref)
    calls.clear()
    x = jax.random.normal(jax.random.key(2), (3, 5, 32), jnp.bfloat16)
    block = Block(2, impl="cudnn", dtype=jnp.bfloat16)
    block_params = block.init(jax.random.key(3), x)
    calls.clear()
    block.apply(block_params, x)
    assert calls == [("cudnn", 6, 6)]
