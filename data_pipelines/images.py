"""Frames in the data pipelines: `tf_resize`, the contract's resize (`seer_contract.images`) inside the tf.data
reader, and `encode_jpeg`, the writers' encoder. In-memory trajectories use the contract's numpy `resize`.
"""

from __future__ import annotations

import functools
import io

import numpy as np
from PIL import Image

from seer_contract.images import apply_weights, frame_weights


def encode_jpeg(image: np.ndarray, quality: int = 95) -> bytes:
    """(H, W, 3) uint8 -> JPEG bytes (PIL, libjpeg-turbo); used by the converters and synthetic data."""
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


def tf_resize(image, size: int):
    """A decoded (H, W, 3) uint8 tensor -> (S, S, 3) uint8 tensor, the same pixels as `seer_contract.images.resize`.

    The frame size is known only when the graph runs, so the weights come from the contract through
    `tf.numpy_function` (cached per frame size); the two passes run as TensorFlow float32 einsums on the CPU.
    """
    from data_pipelines.tf_setup import tf

    shape = tf.shape(image)
    h, w = shape[0], shape[1]

    def resize():
        rows, cols = tf.numpy_function(functools.partial(frame_weights, size=size), [h, w],
                                       [tf.float32, tf.float32], stateful=False)
        x = apply_weights(tf.cast(image, tf.float32), rows, cols, tf.experimental.numpy)
        return tf.cast(x, tf.uint8)

    out = tf.cond(tf.logical_and(tf.equal(h, size), tf.equal(w, size)), lambda: image, resize)
    return tf.ensure_shape(out, (size, size, 3))
