"""`model.vision_gelu="tanh"`: the frozen MAE with the tanh GELU, against the exact (erf) GELU it was trained with.

The tolerance below is what the option promises for a ViT-B/16 at 224 px in bf16 (the Seer presets'
`vision_dtype`): relative error of the features (Frobenius) against the exact GELU in fp32 at most 1.5x
that of the exact GELU in bf16, and every token's cosine at least 0.999, with random-init weights (no MAE
checkpoint can be downloaded here). The bound is not known for the released MAE weights.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from seer_jax.config import get_preset, override
from seer_jax.model.seer import Seer
from seer_jax.model.vit import MAEViT


def test_tanh_gelu_features_stay_within_the_stated_tolerance():
    images = jnp.asarray(np.random.default_rng(1).normal(size=(2, 224, 224, 3)), jnp.float32)
    params = jax.jit(MAEViT().init)(jax.random.key(0), images)

    def features(dtype, activation):
        return jax.jit(MAEViT(dtype=dtype, activation=activation).apply)(params, images).astype(jnp.float32)

    ref = features(jnp.float32, "gelu")
    tanh32 = features(jnp.float32, "gelu_tanh")
    assert 0 < float(jnp.max(jnp.abs(tanh32 - ref)))  # the option changes the encoder

    def errors(y):
        cos = jnp.sum(y * ref, -1) / (jnp.linalg.norm(y, axis=-1) * jnp.linalg.norm(ref, axis=-1))
        return float(jnp.linalg.norm(y - ref) / jnp.linalg.norm(ref)), float(cos.min())

    rel_tanh, cos_tanh = errors(features(jnp.bfloat16, "gelu_tanh"))
    rel_bf16, _ = errors(features(jnp.bfloat16, "gelu"))
    assert rel_tanh <= 1.5 * rel_bf16 and cos_tanh >= 0.999


def test_the_option_reaches_the_mae_and_is_checked():
    def mae_activation(cfg):
        return Seer(cfg.model).init_with_output(jax.random.key(0), method=lambda m: m.vision_encoder.activation)[0]

    assert mae_activation(override(get_preset("tiny"), ["model.vision_gelu=tanh"])) == "gelu_tanh"
    assert mae_activation(get_preset("tiny")) == "gelu"
    with pytest.raises(ValueError, match="model.vision_gelu='fast' is not one of 'exact', 'tanh'"):
        override(get_preset("tiny"), ["model.vision_gelu=fast"])
