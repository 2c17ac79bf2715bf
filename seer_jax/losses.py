"""Seer's losses (reference section 3), with masks for padded window steps.

  arm       smooth-L1 (beta 1) on the 6 arm values, mean over supervised elements
  gripper   binary cross-entropy on the sigmoid probability (log clamped at -100, as torch), weight 0.01
  foresight MSE against norm-pix targets (per-patch mean and unbiased variance + 1e-6) of frame t + n,
            mean of the two views; weight `image_weight` (reference 0.1, paper 0.5)
Only the first K' = K - atten_goal timesteps are supervised. Masks mark real (not padded) targets; with
all-true masks every loss equals the reference's plain mean. The foresight targets are the window's
frames[:, n:n+K'], or, in a frozen-feature batch (no pixels for the model), its `foresight_frames`, or, in a
clip batch, the same frames of each window taken from its clip.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from seer_contract.batch import CLIP_FRAMES, FORESIGHT, clip_windows, windows_per_clip
from seer_jax.config import ModelConfig, TrainConfig
from seer_jax.model.seer import clip_normalize



def patchify(images: jax.Array, patch_size: int) -> jax.Array:
    """(..., H, W, 3) -> (..., P, p*p*3) in MAE order: patches row-major, inside a patch (row, col, channel)."""
    *lead, h, w, c = images.shape
    gh, gw = h // patch_size, w // patch_size
    x = images.reshape(*lead, gh, patch_size, gw, patch_size, c)
    x = jnp.moveaxis(x, -4, -3)  # (..., gh, gw, p, p, c)
    return x.reshape(*lead, gh * gw, patch_size * patch_size * c)


def norm_pix(patches: jax.Array, eps: float = 1e-6) -> jax.Array:
    """Per-patch normalisation: subtract the mean and divide by sqrt(unbiased variance + eps)."""
    mean = patches.mean(axis=-1, keepdims=True)
    var = patches.var(axis=-1, keepdims=True, ddof=1)
    return (patches - mean) / jnp.sqrt(var + eps)


def masked_mean(values: jax.Array, mask: jax.Array) -> jax.Array:
    """Mean of `values` over the entries where `mask` (broadcast to values' shape) is true."""
    mask = jnp.broadcast_to(mask, values.shape).astype(values.dtype)
    return (values * mask).sum() / jnp.maximum(mask.sum(), 1.0)


def arm_loss(pred: jax.Array, target: jax.Array, mask: jax.Array) -> jax.Array:
    """Smooth-L1 with beta 1 (= Huber with delta 1). pred/target (B, K', A, 6), mask (B, K', A)."""
    diff = jnp.abs(pred - target)
    per = jnp.where(diff < 1.0, 0.5 * diff**2, diff - 0.5)
    return masked_mean(per, mask[..., None])


def gripper_loss(logits: jax.Array, target: jax.Array, mask: jax.Array) -> jax.Array:
    """BCE of sigmoid(logits) against targets in {0, 1}; logs clamped at -100. logits/target (B, K', A)."""
    log_p = jnp.maximum(jax.nn.log_sigmoid(logits), -100.0)
    log_not_p = jnp.maximum(jax.nn.log_sigmoid(-logits), -100.0)
    return masked_mean(-(target * log_p + (1.0 - target) * log_not_p), mask)


def foresight_loss(pred: jax.Array, target_images: jax.Array, mask: jax.Array, patch_size: int) -> jax.Array:
    """pred (B, K', 2, P, 3p^2), target_images (B, K', 2, H, W, 3) normalised pixels, mask (B, K').

    Norm-pix MSE per view, averaged over the two views.
    """
    target = norm_pix(patchify(target_images.astype(jnp.float32), patch_size))
    per = ((pred - target) ** 2).mean(axis=(-2, -1))  # (B, K', 2)
    return 0.5 * (masked_mean(per[..., 0], mask) + masked_mean(per[..., 1], mask))


def model_inputs(batch: dict, cfg: ModelConfig) -> tuple[jax.Array, jax.Array]:
    """Images (B, K, 2, H, W, 3) CLIP-normalised and state (B, K, S) from a pipeline batch."""
    k = cfg.seq_len
    return clip_normalize(batch["frames"][:, :k]), batch["state"][:, :k]


def foresight_frames(batch: dict, supervised: int, future_steps: int) -> jax.Array:
    """The uint8 foresight targets (B, K', 2, H, W, 3): frames t + n of the K' supervised steps."""
    if FORESIGHT in batch:
        return batch[FORESIGHT]
    kp, n = supervised, future_steps
    if CLIP_FRAMES in batch:
        return clip_windows(batch[CLIP_FRAMES], windows_per_clip(batch), n, kp)
    frames = batch["frames"][:, n:n + kp]
    if frames.shape[1] != kp:
        raise ValueError(f"the window holds {batch['frames'].shape[1]} frames; foresight needs {kp + n} "
                         f"(K' = {kp} supervised steps + n = {n})")
    return frames


def seer_loss(outputs: dict, batch: dict, cfg: ModelConfig, tcfg: TrainConfig, future_steps: int,
              pad_mask: bool = True) -> tuple[jax.Array, dict]:
    """Total loss and its terms for Seer `outputs` on a pipeline `batch` (see data_pipelines' batch schema).

    With `pad_mask=False` padded window steps are supervised like data (the reference's behaviour).
    """
    kp, n = cfg.supervised_steps, future_steps
    actions = batch["actions"][:, :kp].astype(jnp.float32)
    action_mask = batch["action_mask"][:, :kp]
    target_images = clip_normalize(foresight_frames(batch, kp, n))
    image_mask = batch["frame_mask"][:, n:n + kp]
    if not pad_mask:
        action_mask, image_mask = jnp.ones_like(action_mask), jnp.ones_like(image_mask)
    terms = {
        "arm": arm_loss(outputs["arm"][:, :kp], actions[..., :6], action_mask),
        "gripper": gripper_loss(outputs["gripper_logits"][:, :kp, :, 0], actions[..., 6], action_mask),
    }
    total = jnp.zeros((), jnp.float32)
    if tcfg.loss_action:
        total = total + tcfg.arm_weight * terms["arm"] + tcfg.gripper_weight * terms["gripper"]
    if tcfg.loss_image and "foresight" in outputs:
        terms["image"] = foresight_loss(outputs["foresight"][:, :kp], target_images, image_mask, cfg.patch_size)
        total = total + tcfg.image_weight * terms["image"]
    terms["total"] = total
    return total, terms
