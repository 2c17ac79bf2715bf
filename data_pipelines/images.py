"""CLIP-style image resizing (the reference's preprocessing, minus the normalisation): resize the shorter
side to S with bicubic (antialiased) interpolation, then centre-crop S x S. Sizes and crop offsets follow
torchvision: the long side becomes int(S * long / short), the crop starts at round((side - S) / 2).

`tf_resize` runs inside the tf.data reader; `np_resize` (PIL) serves in-memory trajectories and tools.
Images already S x S pass through untouched. `encode_jpeg` is the writers' encoder.
"""

from __future__ import annotations

import io

import numpy as np
from PIL import Image


def encode_jpeg(image: np.ndarray, quality: int = 95) -> bytes:
    """(H, W, 3) uint8 -> JPEG bytes (PIL, libjpeg-turbo); used by the converters and synthetic data."""
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


def resized_shape(h: int, w: int, size: int) -> tuple[int, int]:
    if h <= w:
        return size, int(size * w / h)
    return int(size * h / w), size


def np_resize(image: np.ndarray, size: int) -> np.ndarray:
    """(H, W, 3) uint8 -> (S, S, 3) uint8."""
    h, w = image.shape[:2]
    if (h, w) == (size, size):
        return image
    nh, nw = resized_shape(h, w, size)
    r = np.asarray(Image.fromarray(image).resize((nw, nh), Image.BICUBIC))
    top, left = int(round((nh - size) / 2.0)), int(round((nw - size) / 2.0))
    return r[top:top + size, left:left + size]


def tf_resize(image, size: int):
    """A decoded (H, W, 3) uint8 tensor -> (S, S, 3) uint8 tensor."""
    from data_pipelines.tf_setup import tf

    shape = tf.shape(image)
    h, w = shape[0], shape[1]

    def resize():
        short = tf.minimum(h, w)
        nh = tf.where(h <= w, size, (size * h) // short)
        nw = tf.where(h <= w, (size * w) // short, size)
        r = tf.image.resize(image, tf.stack([nh, nw]), method="bicubic", antialias=True)
        r = tf.cast(tf.clip_by_value(tf.round(r), 0.0, 255.0), tf.uint8)
        top = tf.cast(tf.round(tf.cast(nh - size, tf.float32) / 2.0), tf.int32)
        left = tf.cast(tf.round(tf.cast(nw - size, tf.float32) / 2.0), tf.int32)
        return r[top:top + size, left:left + size]

    out = tf.cond(tf.logical_and(tf.equal(h, size), tf.equal(w, size)), lambda: image, resize)
    return tf.ensure_shape(out, (size, size, 3))
