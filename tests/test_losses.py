"""Loss values on hand-made inputs, and agreement with torch's functional losses."""

from dataclasses import replace

import jax.numpy as jnp
import numpy as np
import pytest

from seer_jax.config import TINY, TrainConfig
from seer_jax.losses import arm_loss, foresight_loss, gripper_loss, masked_mean, norm_pix, patchify, seer_loss


def test_patchify_is_mae_order():
    # pixel value = 100 * row + 10 * col + channel on an 4x4 image with 2x2 patches
    r, c, ch = np.meshgrid(np.arange(4), np.arange(4), np.arange(3), indexing="ij")
    img = jnp.asarray((100 * r + 10 * c + ch)[None], jnp.float32)
    p = np.asarray(patchify(img, 2))[0]
    assert p.shape == (4, 12)
    # patch 1 is row-block 0, col-block 1; inside, (row, col, channel) order
    np.testing.assert_array_equal(p[1], [20, 21, 22, 30, 31, 32, 120, 121, 122, 130, 131, 132])
    np.testing.assert_array_equal(p[2][:3], [200, 201, 202])


def test_norm_pix_uses_unbiased_variance():
    x = jnp.asarray([[1.0, 2.0, 3.0, 4.0]])
    expected = (np.array([1, 2, 3, 4]) - 2.5) / np.sqrt(np.var([1, 2, 3, 4], ddof=1) + 1e-6)
    np.testing.assert_allclose(np.asarray(norm_pix(x))[0], expected, rtol=1e-6)


def test_arm_loss_smooth_l1_and_mask():
    pred = jnp.zeros((1, 1, 2, 6))
    target = jnp.asarray(np.array([[[[0.5] * 6, [2.0] * 6]]]), jnp.float32)
    both = arm_loss(pred, target, jnp.ones((1, 1, 2), bool))
    assert np.isclose(float(both), (0.125 + 1.5) / 2)
    first = arm_loss(pred, target, jnp.asarray([[[True, False]]]))
    assert np.isclose(float(first), 0.125)


def test_gripper_bce_and_clamp():
    logits = jnp.asarray([[[0.0, 1000.0, -1000.0]]])
    target = jnp.asarray([[[1.0, 1.0, 1.0]]])
    mask = jnp.ones((1, 1, 3), bool)
    # ln 2, 0, and the clamp at 100 for a confident wrong answer
    assert np.isclose(float(gripper_loss(logits, target, mask)), (np.log(2) + 0 + 100) / 3, rtol=1e-6)


def test_foresight_loss_closed_form():
    rng = np.random.default_rng(0)
    target = jnp.asarray(rng.normal(size=(2, 3, 2, 8, 8, 3)), jnp.float32)
    pred = jnp.zeros((2, 3, 2, 4, 48))
    # With zero predictions the per-patch MSE of norm-pix targets is (n-1)/n * var/(var+eps) ~ (n-1)/n.
    loss = float(foresight_loss(pred, target, jnp.ones((2, 3), bool), 4))
    assert np.isclose(loss, 47 / 48, rtol=1e-4)
    # A perfect prediction of one view halves the loss (mean of the two views).
    perfect = norm_pix(patchify(target, 4))
    half = float(foresight_loss(pred.at[:, :, 0].set(perfect[:, :, 0]), target, jnp.ones((2, 3), bool), 4))
    assert np.isclose(half, 0.5 * 47 / 48, rtol=1e-4)


def test_masked_mean_ignores_masked_entries():
    assert float(masked_mean(jnp.asarray([1.0, 100.0]), jnp.asarray([True, False]))) == 1.0
    assert float(masked_mean(jnp.asarray([1.0, 3.0]), jnp.asarray([False, False]))) == 0.0


def _batch(cfg, rng, b=2, window=None):
    kp, a = cfg.supervised_steps, cfg.action_pred_steps
    window = window or cfg.seq_len + 3
    return dict(
        frames=rng.integers(0, 256, (b, window, 2, cfg.image_size, cfg.image_size, 3), dtype=np.uint8),
        frame_mask=np.ones((b, window), bool),
        state=rng.normal(size=(b, window, 7)).astype(np.float32),
        actions=np.concatenate([rng.uniform(-1, 1, (b, kp, a, 6)), rng.integers(0, 2, (b, kp, a, 1))], -1).astype(np.float32),
        action_mask=np.ones((b, kp, a), bool),
    )


def _outputs(cfg, rng, b=2):
    k, a = cfg.seq_len, cfg.action_pred_steps
    return dict(arm=jnp.asarray(np.tanh(rng.normal(size=(b, k, a, 6))), jnp.float32),
                gripper_logits=jnp.asarray(rng.normal(size=(b, k, a, 1)), jnp.float32),
                foresight=jnp.asarray(rng.normal(size=(b, k, 2, cfg.num_patches, cfg.patch_dim)), jnp.float32))


def test_seer_loss_matches_torch_reference():
    torch = pytest.importorskip("torch")
    import torch.nn.functional as F

    cfg, tcfg = TINY, TrainConfig()
    rng = np.random.default_rng(1)
    batch, out = _batch(cfg, rng), _outputs(cfg, rng)
    total, terms = seer_loss(out, batch, cfg, tcfg, future_steps=3)
    kp = cfg.supervised_steps
    arm = F.smooth_l1_loss(torch.tensor(np.asarray(out["arm"][:, :kp])), torch.tensor(batch["actions"][..., :6]))
    prob = torch.sigmoid(torch.tensor(np.asarray(out["gripper_logits"][:, :kp, :, 0])))
    grip = F.binary_cross_entropy(prob, torch.tensor(batch["actions"][..., 6]))
    # Foresight target: frames t+3 CLIP-normalised, patchified, per-patch normalised.
    mean = torch.tensor([0.48145466, 0.4578275, 0.40821073])
    std = torch.tensor([0.26862954, 0.26130258, 0.27577711])
    imgs = (torch.tensor(batch["frames"][:, 3:3 + kp]).float() / 255 - mean) / std  # (B, K', 2, H, W, 3)
    p = cfg.patch_size
    b, _, _, h, w, _ = imgs.shape
    x = imgs.reshape(b, kp, 2, h // p, p, w // p, p, 3).permute(0, 1, 2, 3, 5, 4, 6, 7).reshape(b, kp, 2, -1, p * p * 3)
    x = (x - x.mean(-1, keepdim=True)) / (x.var(-1, keepdim=True) + 1e-6) ** 0.5
    pred = torch.tensor(np.asarray(out["foresight"][:, :kp]))
    img = 0.5 * (F.mse_loss(pred[:, :, 0], x[:, :, 0]) + F.mse_loss(pred[:, :, 1], x[:, :, 1]))
    np.testing.assert_allclose(float(terms["arm"]), arm.item(), rtol=1e-5)
    np.testing.assert_allclose(float(terms["gripper"]), grip.item(), rtol=1e-5)
    np.testing.assert_allclose(float(terms["image"]), img.item(), rtol=1e-5)
    np.testing.assert_allclose(float(total), arm.item() + 0.01 * grip.item() + 0.1 * img.item(), rtol=1e-5)


def test_seer_loss_supervises_k_prime_steps_and_masks_padding():
    cfg = replace(TINY, seq_len=6, atten_goal=2, atten_goal_state=True, atten_only_obs=True)
    rng = np.random.default_rng(2)
    batch, out = _batch(cfg, rng, window=6), _outputs(cfg, rng)
    assert batch["actions"].shape[1] == 4  # K' = 6 - 2
    _, base = seer_loss(out, batch, cfg, TrainConfig(), future_steps=2)
    # Outputs of the trailing goal-only steps carry no loss.
    out2 = dict(out, arm=out["arm"].at[:, 4:].set(0.9), foresight=out["foresight"].at[:, 4:].set(5.0))
    _, same = seer_loss(out2, batch, cfg, TrainConfig(), future_steps=2)
    for k in base:
        assert np.isclose(float(base[k]), float(same[k]))
    # Padded steps change nothing when masked, and do count with pad_mask=False (the reference).
    padded = dict(batch, action_mask=batch["action_mask"].copy(), frame_mask=batch["frame_mask"].copy())
    padded["action_mask"][:, 3] = False
    padded["frame_mask"][:, 2 + 3] = False
    out3 = dict(out, arm=out["arm"].at[:, 3].set(-0.99), foresight=out["foresight"].at[:, 3].set(9.0))
    _, masked = seer_loss(out3, padded, cfg, TrainConfig(), future_steps=2)
    _, masked_ref = seer_loss(out, padded, cfg, TrainConfig(), future_steps=2)
    _, unmasked = seer_loss(out3, padded, cfg, TrainConfig(), future_steps=2, pad_mask=False)
    for k in ("arm", "image"):
        assert np.isclose(float(masked[k]), float(masked_ref[k]), rtol=1e-6)
        assert float(unmasked[k]) > float(masked[k])


def test_seer_loss_rejects_a_short_window():
    rng = np.random.default_rng(3)
    batch, out = _batch(TINY, rng, window=TINY.seq_len), _outputs(TINY, rng)
    with pytest.raises(ValueError, match="foresight needs"):
        seer_loss(out, batch, TINY, TrainConfig(), future_steps=3)


def test_loss_weights_and_switches():
    rng = np.random.default_rng(4)
    batch, out = _batch(TINY, rng), _outputs(TINY, rng)
    _, t = seer_loss(out, batch, TINY, TrainConfig(), future_steps=3)
    paper, _ = seer_loss(out, batch, TINY, TrainConfig(image_weight=0.5), future_steps=3)
    assert np.isclose(float(paper), float(t["arm"] + 0.01 * t["gripper"] + 0.5 * t["image"]), rtol=1e-6)
    bc, _ = seer_loss(out, batch, TINY, TrainConfig(loss_image=False), future_steps=3)
    assert np.isclose(float(bc), float(t["arm"] + 0.01 * t["gripper"]), rtol=1e-6)
