"""Seer composition: shapes, causality, text paths, initialisation rules, jit'd forward + loss."""

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from seer_jax.config import TINY, get_preset
from seer_jax.losses import model_inputs, seer_loss
from seer_jax.model.seer import Seer, init_params


@pytest.fixture(scope="module")
def tiny():
    return TINY, init_params(TINY, jax.random.key(0))


def _inputs(cfg, b, seed=0):
    rng = np.random.default_rng(seed)
    k, s = cfg.seq_len, cfg.image_size
    images = jnp.asarray(rng.normal(size=(b, k, 2, s, s, 3)), jnp.float32)
    state = jnp.asarray(rng.normal(size=(b, k, cfg.state_dim)), jnp.float32)
    tokens = jnp.asarray(rng.integers(1, 1000, (b, cfg.text_context)), jnp.int32).at[:, 5].set(49407)
    return images, state, tokens


def test_output_shapes(tiny):
    cfg, params = tiny
    images, state, tokens = _inputs(cfg, 3)
    out = jax.jit(Seer(cfg).apply)({"params": params}, images, state, text_tokens=tokens)
    assert out["arm"].shape == (3, cfg.seq_len, cfg.action_pred_steps, 6)
    assert out["gripper_logits"].shape == (3, cfg.seq_len, cfg.action_pred_steps, 1)
    assert out["foresight"].shape == (3, cfg.seq_len, 2, cfg.num_patches, cfg.patch_dim)
    assert np.all(np.abs(np.asarray(out["arm"])) <= 1.0)


def test_block_causal_outputs(tiny):
    cfg, params = tiny
    images, state, tokens = _inputs(cfg, 2)
    f = jax.jit(lambda i, s: Seer(cfg).apply({"params": params}, i, s, text_tokens=tokens))
    base = f(images, state)
    changed = f(images.at[:, 2].add(1.0), state.at[:, 2].add(1.0))
    for key in ("arm", "foresight"):
        np.testing.assert_allclose(np.asarray(base[key][:, :2]), np.asarray(changed[key][:, :2]), atol=1e-6)
        assert not np.allclose(np.asarray(base[key][:, 2:]), np.asarray(changed[key][:, 2:]), atol=1e-4)


def test_text_features_path_equals_token_path(tiny):
    cfg, params = tiny
    images, state, tokens = _inputs(cfg, 2)
    model = Seer(cfg)
    feats = model.apply({"params": params}, tokens, method=lambda m, t: m.text_encoder(t))
    assert feats.shape == (2, cfg.text_embed_dim)
    apply = jax.jit(model.apply)
    a = apply({"params": params}, images, state, text_tokens=tokens)
    b = apply({"params": params}, images, state, text_features=feats)
    np.testing.assert_allclose(np.asarray(a["arm"]), np.asarray(b["arm"]), atol=1e-6)
    with pytest.raises(ValueError, match="exactly one"):
        model.apply({"params": params}, images, state)


def test_shorter_history_is_a_prefix(tiny):
    """With fewer than K steps the outputs equal those of the same steps inside a full window."""
    cfg, params = tiny
    images, state, tokens = _inputs(cfg, 1)
    apply = jax.jit(Seer(cfg).apply)
    full = apply({"params": params}, images, state, text_tokens=tokens)
    part = apply({"params": params}, images[:, :2], state[:, :2], text_tokens=tokens)
    np.testing.assert_allclose(np.asarray(part["arm"]), np.asarray(full["arm"][:, :2]), atol=1e-6)


def test_bad_inputs(tiny):
    cfg, params = tiny
    images, state, tokens = _inputs(cfg, 1)
    model = Seer(cfg)
    with pytest.raises(ValueError, match="images must be"):
        model.apply({"params": params}, images[:, :, :1], state, text_tokens=tokens)
    with pytest.raises(ValueError, match="state must have 7"):
        model.apply({"params": params}, images, state[..., :6], text_tokens=tokens)
    with pytest.raises(ValueError, match="disagree"):
        model.apply({"params": params}, images, state[:, :2], text_tokens=tokens)
    with pytest.raises(ValueError, match="perfect square"):
        replace(TINY, num_obs_token_per_image=5)


def test_gripper_width_state():
    cfg = replace(TINY, gripper_width=True)
    params = init_params(cfg, jax.random.key(1))
    assert params["state_encoder"]["gripper"]["kernel"].shape == (2, cfg.hidden_dim)
    images, state, tokens = _inputs(cfg, 1)
    assert state.shape[-1] == 8
    assert Seer(cfg).apply({"params": params}, images, state, text_tokens=tokens)["arm"].shape[0] == 1


def test_binary_gripper_is_one_hot():
    """Gripper values >= 1 (open) and < 1 (closed, incl. 0 and -1) map to two classes only."""
    cfg, params = TINY, init_params(TINY, jax.random.key(2))
    s = lambda g: jnp.asarray([[[0.1, 0.2, 0.3, 0.0, 0.0, 0.0, g]]], jnp.float32)
    enc = lambda x: np.asarray(Seer(cfg).apply({"params": params}, x, method=Seer.encode_state))
    np.testing.assert_allclose(enc(s(0.0)), enc(s(-1.0)))
    np.testing.assert_allclose(enc(s(1.0)), enc(s(2.0)))
    assert not np.allclose(enc(s(0.0)), enc(s(1.0)))


def test_initialisation_rules():
    cfg = replace(TINY, num_layers=4)
    p = init_params(cfg, jax.random.key(3))
    assert not np.any(np.asarray(p["frs_tokens"])) and not np.any(np.asarray(p["inv_tokens"]))
    assert np.isclose(float(np.std(np.asarray(p["timestep_embedding"]))), 0.02, rtol=0.5)
    latents = np.asarray(p["perceiver_resampler"]["latents"])
    assert 0.5 < latents.std() < 1.5  # N(0, 1), not re-initialised
    # Every Linear outside GPT-2: xavier-uniform kernel, zero bias.
    k = np.asarray(p["text_projector"]["kernel"])
    bound = np.sqrt(6 / sum(k.shape))
    assert np.abs(k).max() <= bound and np.abs(k).max() > 0.8 * bound
    assert not np.any(np.asarray(p["text_projector"]["bias"]))
    # GPT-2: N(0, 0.02) and N(0, 0.02 / sqrt(2 L)) for the output projections.
    h = p["backbone"]["h_0"]
    assert np.isclose(np.asarray(h["attn"]["qkv"]["kernel"]).std(), 0.02, rtol=0.15)
    assert np.isclose(np.asarray(h["mlp"]["fc2"]["kernel"]).std(), 0.02 / np.sqrt(8), rtol=0.15)
    assert np.asarray(p["embedding_norm"]["scale"]).min() == 1.0


def _forward_and_loss(name, b):
    cfg = get_preset(name)
    m = cfg.model
    params = init_params(m, jax.random.key(0))
    rng = np.random.default_rng(0)
    kp, a, window = m.supervised_steps, m.action_pred_steps, cfg.data.window
    batch = dict(
        frames=rng.integers(0, 256, (b, window, 2, m.image_size, m.image_size, 3), dtype=np.uint8),
        frame_mask=np.ones((b, window), bool),
        state=rng.normal(size=(b, window, m.state_dim)).astype(np.float32),
        actions=np.concatenate([rng.uniform(-1, 1, (b, kp, a, 6)), rng.integers(0, 2, (b, kp, a, 1))], -1).astype(np.float32),
        action_mask=np.ones((b, kp, a), bool))
    tokens = jnp.zeros((b, m.text_context), jnp.int32).at[:, 0].set(49406).at[:, 1].set(49407)

    @jax.jit
    def step(params, batch, key):
        images, state = model_inputs(batch, m)
        out = Seer(m).apply({"params": params}, images, state, text_tokens=tokens, deterministic=False,
                            rngs={"dropout": key})
        return seer_loss(out, batch, m, cfg.train, cfg.data.future_steps)

    total, terms = step(params, batch, jax.random.key(1))
    assert np.isfinite(float(total)) and set(terms) == {"arm", "gripper", "image", "total"}
    # random init: foresight MSE of norm-pix targets is about 1 or more, BCE about ln 2
    assert float(terms["image"]) > 0.5 and 0.3 < float(terms["gripper"]) < 2.0


def test_jit_forward_and_loss_cpu_preset_batch_8():
    _forward_and_loss("tiny", 8)


@pytest.mark.slow  # the paper's full shape on the CPU; the tiny shape above runs the same code by default
def test_jit_forward_and_loss_seer_batch_1():
    _forward_and_loss("seer", 1)


def test_frozen_feature_path_equals_pixel_path(tiny):
    cfg, params = tiny
    images, state, tokens = _inputs(cfg, 2)
    model = Seer(cfg)
    feats = jax.jit(lambda p, i: model.apply({"params": p}, i, method=Seer.vision_features))(params, images)
    assert feats.shape == (2, cfg.seq_len, 2, 1 + cfg.num_patches, cfg.vit_width)
    apply = jax.jit(model.apply)
    a = apply({"params": params}, images, state, text_tokens=tokens)
    b = apply({"params": params}, None, state, text_tokens=tokens, vision_features=feats)
    np.testing.assert_allclose(np.asarray(a["arm"]), np.asarray(b["arm"]), atol=1e-6)
    with pytest.raises(ValueError, match="vision features must be"):
        model.apply({"params": params}, None, state, text_tokens=tokens, vision_features=feats[..., :8])


def test_predict_newest_equals_full_predict(tiny):
    cfg, params = tiny
    images, state, tokens = _inputs(cfg, 3)
    model = Seer(cfg)

    def both(p, i, s, t, newest):
        def f(m):
            lang, st, it = m.encode_text(t), m.encode_state(s), m.encode_images(i)
            return m.predict(lang, st, it), m.predict_newest(lang, st, it, newest)
        return model.apply({"params": p}, method=f)

    newest = jnp.asarray([0, 2, cfg.seq_len - 1])
    full, last = jax.jit(both)(params, images, state, tokens, newest)
    rows = jnp.arange(3)
    np.testing.assert_allclose(np.asarray(last["arm"]), np.asarray(full["arm"][rows, newest]), atol=1e-5)
    np.testing.assert_allclose(np.asarray(last["gripper_logits"]), np.asarray(full["gripper_logits"][rows, newest]),
                               atol=1e-5)
