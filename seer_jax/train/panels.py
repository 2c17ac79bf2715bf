"""Foresight image panels for TensorBoard: input frame, target frame t+n, predicted frame t+n, per view.

The foresight head predicts norm-pix patches (each patch normalised by its own mean and variance, see
`seer_jax.losses`). For display, each predicted patch is given back the mean and standard deviation of the
target patch (MAE's way of showing norm-pix predictions), un-patchified, and the CLIP normalisation undone.
"""

from __future__ import annotations

import numpy as np

from seer_jax.config import CLIP_MEAN, CLIP_STD, Config


def unpatchify(patches: np.ndarray, patch_size: int, size: int) -> np.ndarray:
    """(..., P, p*p*3) in MAE order -> (..., H, W, 3); the inverse of `seer_jax.losses.patchify`."""
    g = size // patch_size
    *lead, _, _ = patches.shape
    x = patches.reshape(*lead, g, g, patch_size, patch_size, 3)
    x = np.moveaxis(x, -3, -4)  # (..., gh, p, gw, p, 3)
    return x.reshape(*lead, size, size, 3)


def _clip_normalise(frames: np.ndarray) -> np.ndarray:
    return (frames.astype(np.float32) / 255.0 - np.array(CLIP_MEAN, np.float32)) / np.array(CLIP_STD, np.float32)


def _to_uint8(normalised: np.ndarray) -> np.ndarray:
    x = normalised * np.array(CLIP_STD, np.float32) + np.array(CLIP_MEAN, np.float32)
    return np.clip(np.round(x * 255.0), 0, 255).astype(np.uint8)


def denormalise_prediction(pred: np.ndarray, target_frame: np.ndarray, patch_size: int) -> np.ndarray:
    """pred (P, p*p*3) norm-pix for one view, target_frame (H, W, 3) uint8 -> predicted frame (H, W, 3) uint8."""
    from seer_jax.losses import patchify

    size = target_frame.shape[0]
    target = np.asarray(patchify(_clip_normalise(target_frame), patch_size))
    mean = target.mean(-1, keepdims=True)
    std = np.sqrt(target.var(-1, ddof=1, keepdims=True) + 1e-6)
    return _to_uint8(unpatchify(np.asarray(pred, np.float32) * std + mean, patch_size, size))


def foresight_panel(foresight: np.ndarray, targets: np.ndarray, cfg: Config, inputs: np.ndarray | None = None,
                    sample: int = 0, t: int = 0) -> np.ndarray:
    """foresight (B, K, 2, P, p*p*3), targets (B, K', 2, H, W, 3) uint8 frames t+n, inputs (B, >=K, 2, H, W, 3)
    uint8 frames t or None (frozen-feature batches carry no input pixels: that column is black)
    -> (2H, 3W, 3) uint8: rows primary and wrist view; columns frame t, target frame t+n, predicted frame t+n."""
    p = cfg.model.patch_size
    rows = []
    for view in range(2):
        target = targets[sample, t, view]
        pred = denormalise_prediction(foresight[sample, t, view], target, p)
        shown = inputs[sample, t, view] if inputs is not None else np.zeros_like(target)
        rows.append(np.concatenate([shown, target, pred], axis=1))
    return np.concatenate(rows, axis=0)
