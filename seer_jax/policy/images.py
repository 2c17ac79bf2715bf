"""Camera frames -> the model's image input, inside the policy graph."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def preprocess_images(images: jax.Array, size: int) -> jax.Array:
    """(N, H, W, 3) uint8 -> (N, S, S, 3) CLIP-normalised float32.

    Other sizes follow the training pipeline's geometry (`data_pipelines.images`): the shorter side is
    resized to S (bicubic, antialiased), rounded to uint8 levels, and the centre S x S is cropped.
    """
    from data_pipelines.images import resized_shape
    from seer_jax.model.seer import clip_normalize

    n, h, w, _ = images.shape
    if (h, w) != (size, size):
        nh, nw = resized_shape(h, w, size)
        x = jax.image.resize(images.astype(jnp.float32), (n, nh, nw, 3), "bicubic", antialias=True)
        top, left = int(round((nh - size) / 2.0)), int(round((nw - size) / 2.0))
        images = jnp.clip(jnp.round(x), 0.0, 255.0)[:, top:top + size, left:left + size]
    return clip_normalize(images)
