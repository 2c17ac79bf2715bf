"""Frozen-feature mode: precomputed MAE features give the same loss and gradients as pixels."""

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np

from seer_jax import parallel
from seer_jax.config import get_preset
from seer_jax.losses import model_inputs
from seer_jax.model.seer import Seer, init_params, split_frozen
from seer_contract.batch import FEATURES as FEATURE_KEY
from seer_jax.train.step import make_loss_fn


def test_features_replace_the_encoder_exactly():
    cfg = get_preset("tiny")
    cfg = replace(cfg, train=replace(cfg.train, precision="fp32"))
    mesh = parallel.make_mesh(devices=jax.devices()[:1])
    m = cfg.model
    params = init_params(m, jax.random.key(0))
    trainable, frozen = split_frozen(params)
    rng = np.random.default_rng(0)
    b, window, kp, a = 2, cfg.data.window, m.supervised_steps, m.action_pred_steps
    batch = {
        "frames": jnp.asarray(rng.integers(0, 256, (b, window, 2, m.image_size, m.image_size, 3)), jnp.uint8),
        "frame_mask": jnp.ones((b, window), bool),
        "state": jnp.asarray(rng.normal(size=(b, window, 7)), jnp.float32),
        "actions": jnp.asarray(np.concatenate([rng.uniform(-1, 1, (b, kp, a, 6)), rng.integers(0, 2, (b, kp, a, 1))],
                                              -1), jnp.float32),
        "action_mask": jnp.ones((b, kp, a), bool),
        "text_tokens": jnp.zeros((b, 77), jnp.int32).at[:, 0].set(49406).at[:, 1].set(49407),
    }
    images, _ = model_inputs(batch, m)
    feats = Seer(m).apply({"params": params}, images, method=Seer.vision_features)
    loss = make_loss_fn(cfg, mesh)
    grad = jax.jit(jax.value_and_grad(lambda p, x: loss(p, frozen, x, jax.random.key(1), False)[0]))
    l_pix, g_pix = grad(trainable, batch)
    l_feat, g_feat = grad(trainable, {**batch, FEATURE_KEY: feats})
    np.testing.assert_allclose(float(l_pix), float(l_feat), rtol=1e-6)
    for x, y in zip(jax.tree.leaves(g_pix), jax.tree.leaves(g_feat)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-7)
