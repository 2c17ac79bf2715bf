"""The one image resize of training and inference: CLIP-style geometry with an integer bicubic kernel.

Geometry (the reference's CLIP preprocessing, minus the normalisation; sizes and offsets as torchvision):
the shorter side becomes S, the longer int(S * long / short), then the centre S x S is kept, starting at
round((side - S) / 2). Frames already S x S are used as they are.

Kernel: separable antialiased bicubic (Keys, a = -0.5; when downscaling, the support is stretched by the
downscale factor, as PIL and TensorFlow do), width first, then height, each pass rounded to uint8 levels
(PIL's order and rounding, which keeps the result close to PIL's bicubic). The weights are integers: each
matrix row is the kernel scaled by 2^12 and rounded to sum exactly to 2^12. A pass is acc = W @ x over
integer levels x in [0, 255] held as float32; every partial sum is an integer of magnitude below 2^24, so
float32 computes it exactly in any summation order, and floor((acc + 2^11) / 2^12) (a division by a power
of two, also exact) gives the same levels on every backend.
This is what makes the data pipeline (TensorFlow), in-memory data (numpy) and the jitted policy step (JAX)
produce the same pixels bit for bit: they share `frame_weights` and `apply_weights` and differ only in the
array module they pass.
"""

from __future__ import annotations

import functools

import numpy as np

WEIGHT_BITS = 12
ONE = 1 << WEIGHT_BITS  # the integer weight that stands for 1.0; a row of weights sums to it
HALF = ONE >> 1


def resized_shape(h: int, w: int, size: int) -> tuple[int, int]:
    """The (height, width) an (h, w) frame is resized to before the centre S x S crop."""
    if h <= w:
        return size, int(size * w / h)
    return int(size * h / w), size


def _keys_cubic(d: np.ndarray) -> np.ndarray:
    """The Keys cubic convolution kernel (a = -0.5) at distances `d`, in units of the (stretched) kernel."""
    d = np.abs(d)
    near = (1.5 * d - 2.5) * d * d + 1.0
    far = ((-0.5 * d + 2.5) * d - 4.0) * d + 2.0
    return np.where(d <= 1.0, near, np.where(d < 2.0, far, 0.0))


def resize_weights(in_len: int, out_len: int) -> np.ndarray:
    """(out_len, in_len) int32: one axis of the bicubic resize, each row summing exactly to `ONE`.

    Output pixel i samples the input at its centre (i + 0.5) * in_len / out_len; taps that fall outside
    the image are dropped and the rest renormalised (as PIL does). Rounding each row to integers leaves
    a remainder, which goes to the row's largest tap, so a constant image stays that constant.
    """
    if in_len < 1 or out_len < 1:
        raise ValueError(f"resize lengths must be >= 1, got {in_len} -> {out_len}")
    scale = in_len / out_len
    stretch = max(scale, 1.0)  # antialiasing: when downscaling, the kernel spans `scale` input pixels per unit
    centres = (np.arange(out_len) + 0.5) * scale
    taps = _keys_cubic((np.arange(in_len)[None, :] + 0.5 - centres[:, None]) / stretch)
    taps /= taps.sum(axis=1, keepdims=True)
    weights = np.rint(taps * ONE).astype(np.int64)
    rows = np.arange(out_len)
    weights[rows, np.argmax(taps, axis=1)] += ONE - weights.sum(axis=1)
    return weights.astype(np.int32)


@functools.lru_cache(maxsize=64)
def frame_weights(h: int, w: int, size: int) -> tuple[np.ndarray, np.ndarray]:
    """The (S, h) height and (S, w) width matrices (float32 holding integers) of resize-then-centre-crop.

    The crop is folded in: only the rows of the kept output pixels are computed. The arrays are cached and
    read-only (the JAX step embeds them as constants; the TensorFlow reader fetches them per frame size).
    """
    h, w, size = int(h), int(w), int(size)
    out = []
    for in_len, resized in zip((h, w), resized_shape(h, w, size)):
        offset = int(round((resized - size) / 2.0))
        m = resize_weights(in_len, resized)[offset:offset + size].astype(np.float32)
        m.setflags(write=False)
        out.append(m)
    return out[0], out[1]


def apply_weights(x, rows, cols, xp=np, **einsum_kwargs):
    """(..., H, W, C) float32 integer levels -> (..., S, S, C) float32 integer levels in [0, 255].

    `xp` is the array module (numpy, jax.numpy, tf.experimental.numpy); `einsum_kwargs` go to its einsum
    (JAX needs precision=HIGHEST so that float32 stays float32 on accelerators).
    """
    x = xp.einsum("tw,...hwc->...htc", cols, x, **einsum_kwargs)
    x = xp.clip(xp.floor((x + HALF) / ONE), 0, 255)
    x = xp.einsum("sh,...htc->...stc", rows, x, **einsum_kwargs)
    return xp.clip(xp.floor((x + HALF) / ONE), 0, 255)


def resize(images: np.ndarray, size: int) -> np.ndarray:
    """(..., H, W, 3) uint8 -> (..., S, S, 3) uint8 (numpy): in-memory trajectories and tools."""
    h, w = images.shape[-3:-1]
    if (h, w) == (size, size):
        return images
    rows, cols = frame_weights(h, w, size)
    x = apply_weights(np.asarray(images, np.float32), rows, cols, optimize=True)
    return x.astype(np.uint8)
