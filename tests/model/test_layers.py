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

