"""The learned instruction embedding: word tokens only, order-free, separating instructions, trainable."""

import jax
import jax.numpy as jnp
import numpy as np
from dataclasses import replace

from seer_jax.config import get_preset
from seer_jax.model.instruction import EOT_TOKEN, SOT_TOKEN, BagOfTokens
from seer_jax.model.seer import Seer, init_params


def _ids(*words, length=77):
    ids = np.zeros(length, np.int32)
    seq = [SOT_TOKEN, *words, EOT_TOKEN]
    ids[:len(seq)] = seq
    return ids


def test_bag_of_tokens_reads_words_only_and_ignores_order():
    m = BagOfTokens(vocab_size=49408, context_length=77, embed_dim=16)
    a, b, c = _ids(5, 9, 300), _ids(300, 5, 9), _ids(5, 9, 301)
    params = m.init(jax.random.key(0), jnp.asarray(a[None]))
    out = np.asarray(m.apply(params, jnp.asarray(np.stack([a, b, c]))))
    np.testing.assert_allclose(out[0], out[1], atol=1e-5)  # order-free
    assert np.abs(out[0] - out[2]).max() > 0.1  # one word apart -> apart
    emb = params["params"]["token_embedding"]["embedding"]
    words = np.asarray(emb)[[5, 9, 300]].mean(0)
    ln = (words - words.mean()) / np.sqrt(words.var() + 1e-5)
    np.testing.assert_allclose(out[0], ln, atol=1e-4)  # SOT, EOT and the zero padding are left out

    def loss(p):
        return m.apply(p, jnp.asarray(a[None])).sum() ** 2
    g = np.asarray(jax.grad(loss)(params)["params"]["token_embedding"]["embedding"])
    used = np.flatnonzero(np.abs(g).sum(1))
    assert set(used) <= {5, 9, 300} and len(used) > 0


def test_seer_with_the_instruction_embedding():
    cfg = replace(get_preset("tiny").model, text_encoder="bag_of_tokens")
    params = init_params(cfg, jax.random.key(0))
    assert set(params["text_encoder"]) == {"token_embedding", "ln"}
    k, s = cfg.seq_len, cfg.image_size
    tokens = jnp.asarray(np.stack([_ids(5, 9), _ids(7, 8)]))
    out = Seer(cfg).apply({"params": params}, jnp.zeros((2, k, 2, s, s, 3)), jnp.zeros((2, k, 7)), text_tokens=tokens)
    assert np.abs(np.asarray(out["arm"][0] - out["arm"][1])).max() > 0  # the instruction reaches the actions
