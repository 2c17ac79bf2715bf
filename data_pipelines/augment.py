"""Frame augmentation: the reference's random shift, and optional Octo-style crop and colour jitter.

Random shift (DrQ-style, reference section 4): each view is replicate-padded by `pad` pixels (10 static,
4 wrist) and an S x S crop is taken at offsets (oy, ox) drawn from {1, ..., 2 pad} (the reference's range:
shifts of -(pad-1) .. +pad pixels). `per_frame` draws an offset for every frame of every window (the
reference); `per_window` draws one per window and view. Crop and jitter follow the same mode.

Random resized crop (crop_scale > 0): a box of area fraction U(crop_scale, 1) and aspect ratio
U(0.9, 1.1), bilinearly resized back to S x S. Colour jitter (color_jitter): brightness +-0.1,
contrast x U(0.9, 1.1), saturation x U(0.9, 1.1), hue rotated by +-0.05 of a turn (a rotation in YIQ
space), the ranges of Octo's example config, applied in that order on [0, 1] pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal, get_args

import numpy as np

# per_frame: an offset per frame of every window (the reference); per_window: one per window and view.
ShiftMode = Literal["per_frame", "per_window"]
SHIFT_MODES: tuple[str, ...] = get_args(ShiftMode)


def feature_mode_conflict(spec: "AugmentSpec", features_dir: str | None) -> str | None:
    """Why frames augmented by `spec` cannot train in frozen-feature mode (reading `features_dir`), or None:
    stored MAE features are fixed, so no pixel augmentation (random shift pads, resized crop, colour jitter)
    can apply."""
    asked = [f"data.{k}={v}" for k, v in (("rgb_pad", spec.pads[0]), ("gripper_pad", spec.pads[1]),
                                           ("crop_scale", spec.crop_scale), ("color_jitter", spec.color_jitter)) if v]
    if not features_dir or not asked:
        return None
    return (f"frozen-feature mode (data.features_dir={features_dir}) trains without pixel augmentation: stored "
            f"MAE features cannot be random-shifted, cropped or colour-jittered, but {', '.join(asked)} ask for "
            f"it; set data.rgb_pad=0 data.gripper_pad=0 data.crop_scale=0 data.color_jitter=false, or train "
            f"from pixels (no data.features_dir)")


def fill_edges(padded: np.ndarray, pad: int) -> None:
    """(T, H + 2 pad, W + 2 pad, 3) whose interior holds the frames: write the border, replicating the
    interior's edge pixels (rows first, then whole columns, so the corners take the corner pixels)."""
    if pad == 0:
        return
    h, w = padded.shape[1] - 2 * pad, padded.shape[2] - 2 * pad
    padded[:, :pad, pad:pad + w] = padded[:, pad:pad + 1, pad:pad + w]
    padded[:, pad + h:, pad:pad + w] = padded[:, pad + h - 1:pad + h, pad:pad + w]
    padded[:, :, :pad] = padded[:, :, pad:pad + 1]
    padded[:, :, pad + w:] = padded[:, :, pad + w - 1:pad + w]


def pad_edge(images: np.ndarray, pad: int) -> np.ndarray:
    """(T, H, W, 3) -> (T, H + 2 pad, W + 2 pad, 3), replicating the edge pixels."""
    if pad == 0:
        return images
    t, h, w, c = images.shape
    padded = np.empty((t, h + 2 * pad, w + 2 * pad, c), images.dtype)
    padded[:, pad:pad + h, pad:pad + w] = images
    fill_edges(padded, pad)
    return padded


class EdgePadding:
    """A window pool's store (`WindowPool(store=...)`) for the loader's threads: a trajectory that enters
    the pool is kept with its views edge-padded for the random shift (`pads`: static, wrist)."""

    def __init__(self, pads: tuple[int, int]):
        self.pads = tuple(pads)

    def enter(self, traj):
        if not any(self.pads):
            return traj
        wrist = None if traj.wrist is None else pad_edge(traj.wrist, self.pads[1])
        return replace(traj, primary=pad_edge(traj.primary, self.pads[0]), wrist=wrist, pads=self.pads)

    def leave(self, traj) -> None:
        pass


@dataclass(frozen=True)
class AugmentSpec:
    pads: tuple[int, int]  # (static, wrist)
    shift_mode: str = "per_frame"
    crop_scale: float = 0.0
    color_jitter: bool = False
    enabled: bool = True  # False: centre crops (offset = pad), no crop/jitter (evaluation-like frames)

    def __post_init__(self):
        if self.shift_mode not in SHIFT_MODES:
            raise ValueError(f"shift_mode {self.shift_mode!r} is not one of {SHIFT_MODES}")
        if not 0.0 <= self.crop_scale < 1.0 + 1e-9:
            raise ValueError(f"crop_scale {self.crop_scale} must be in [0, 1] (0 = off)")
        if min(self.pads) < 0:
            raise ValueError(f"pads {self.pads} must be >= 0")


# Colour jitter's draws: brightness delta, contrast and saturation factors, hue rotation (turns).
JITTER_RANGES = ((-0.1, 0.1), (0.9, 1.1), (0.9, 1.1), (-0.05, 0.05))


@dataclass
class AugmentDraw:
    """Every random number one batch's augmentation uses, drawn up front (so threads stay deterministic)."""

    offsets: np.ndarray  # (B, L, 2 views, 2) int: top-left corner in the padded frame
    crop_boxes: np.ndarray | None  # (B, L, 2, 4) normalised [y1, x1, y2, x2]
    jitter: np.ndarray | None  # (B, L, 2, 4): brightness delta, contrast, saturation, hue (turns)


def draw(rng: np.random.Generator, spec: AugmentSpec, batch: int, length: int) -> AugmentDraw:
    per = length if spec.shift_mode == "per_frame" else 1
    shape = (batch, per, 2)
    offsets = np.empty(shape + (2,), np.int64)
    for v, pad in enumerate(spec.pads):
        if spec.enabled and pad > 0:
            offsets[:, :, v] = rng.integers(1, 2 * pad + 1, size=(batch, per, 2))
        else:
            offsets[:, :, v] = pad
    boxes = jitter = None
    if spec.enabled and spec.crop_scale > 0:
        area = rng.uniform(spec.crop_scale, 1.0, shape)
        ratio = np.exp(rng.uniform(np.log(0.9), np.log(1.1), shape))
        h = np.minimum(np.sqrt(area / ratio), 1.0)
        w = np.minimum(np.sqrt(area * ratio), 1.0)
        y1 = rng.uniform(0.0, 1.0, shape) * (1.0 - h)
        x1 = rng.uniform(0.0, 1.0, shape) * (1.0 - w)
        boxes = np.stack([y1, x1, y1 + h, x1 + w], axis=-1).astype(np.float32)
    if spec.enabled and spec.color_jitter:
        jitter = np.stack([rng.uniform(lo, hi, shape) for lo, hi in JITTER_RANGES], axis=-1)
    d = AugmentDraw(offsets, boxes, jitter)
    if per != length:  # per window: broadcast over the frames
        d.offsets = np.repeat(d.offsets, length, axis=1)
        d.crop_boxes = None if boxes is None else np.repeat(boxes, length, axis=1)
        d.jitter = None if jitter is None else np.repeat(jitter, length, axis=1)
    return d


def shift_crops(out: np.ndarray, views: tuple, idx: np.ndarray, offsets: np.ndarray) -> None:
    """One window's random-shift crops: out[i, v] = views[v][idx[i]] cropped at offsets[i, v] (top-left in
    the padded frame) to out's S x S; a view that is None is written black. out (L, 2, S, S, 3)."""
    S = out.shape[-2]
    for v, images in enumerate(views):
        if images is None:
            out[:, v] = 0
            continue
        for i in range(len(idx)):
            oy, ox = offsets[i, v]
            out[i, v] = images[idx[i], oy:oy + S, ox:ox + S]


def resized_crop(frames: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(N, S, S, 3) uint8 and (N, 4) boxes -> (N, S, S, 3) uint8, bilinear (TensorFlow's crop_and_resize)."""
    from data_pipelines.tf_setup import tf

    s = frames.shape[1:3]
    out = tf.image.crop_and_resize(tf.convert_to_tensor(frames, tf.float32), boxes,
                                   tf.range(frames.shape[0]), s, method="bilinear")
    return np.clip(np.rint(out.numpy()), 0, 255).astype(np.uint8)


_YIQ = np.array([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]], np.float32)
_RGB = np.linalg.inv(_YIQ).astype(np.float32)
_GRAY = np.array([0.299, 0.587, 0.114], np.float32)


def jitter_colors(frames, params, xp=np):
    """(N, S, S, 3) uint8 and (N, 4) [brightness, contrast, saturation, hue] -> uint8. `xp` is numpy (the
    loader) or jax.numpy (the resident path, inside jit): the same maths for both."""
    x = frames.astype(xp.float32) / 255.0
    b, c, s = (params[:, i].astype(xp.float32)[:, None, None, None] for i in range(3))
    x = x + b
    mean = x.mean(axis=(1, 2), keepdims=True)
    x = (x - mean) * c + mean
    gray = (x @ xp.asarray(_GRAY))[..., None]
    x = gray + (x - gray) * s
    theta = 2.0 * np.pi * params[:, 3].astype(xp.float32)
    cos, sin = xp.cos(theta), xp.sin(theta)
    one, zero = xp.ones_like(cos), xp.zeros_like(cos)
    rot = xp.stack([xp.stack([one, zero, zero], -1), xp.stack([zero, cos, -sin], -1),
                    xp.stack([zero, sin, cos], -1)], -2)  # (N, 3, 3): rows of the rotation in YIQ's I-Q plane
    m = xp.asarray(_RGB)[None] @ rot @ xp.asarray(_YIQ)[None]  # (N, 3, 3) acting on column vectors
    x = xp.einsum("nhwc,ndc->nhwd", x, m)
    return xp.clip(xp.rint(x * 255.0), 0, 255).astype(xp.uint8)
