"""Camera frames -> the model's image input, inside the policy graph."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from seer_contract.images import apply_weights, frame_weights


def preprocess_images(images: jax.Array, size: int) -> jax.Array:
    """(N, H, W, 3) uint8 -> (N, S, S, 3) CLIP-normalised float32.

    Frames of another size get the training pipeline's resize (`seer_contract.images`): the same integer
    weights, embedded as constants of the compiled step (the shapes are static), applied with float32 einsums
    at HIGHEST precision, so the pixels match the data pipeline's bit for bit on any backend.
    """
    from seer_jax.model.seer import clip_normalize

    h, w = images.shape[1:3]
    if (h, w) != (size, size):
        rows, cols = frame_weights(h, w, size)
        images = apply_weights(images.astype(jnp.float32), rows, cols, jnp, precision=jax.lax.Precision.HIGHEST)
    return clip_normalize(images)
