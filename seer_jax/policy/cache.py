"""The per-world history cache of the control step: the last K frames, the [LANG] token, recent chunks.

With `cache_history` (default) the cache keeps the already-encoded tokens of the last K frames (image tokens
after the frozen MAE, resampler and projectors; [STATE] tokens), so a step encodes only the newest frame;
without it the cache keeps the preprocessed frames and every step re-encodes the window, as the reference
does. `chunks` and `chunk_valid` hold the last A predicted chunks for temporal ensembling. The layout is
part of the export format: an export's step takes and returns this tree.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def init_cache(cfg, num_worlds: int, cache_history: bool = True) -> dict:
    """The zero cache of `num_worlds` fresh episodes. `cfg` is a ModelConfig."""
    n, k, d, a = num_worlds, cfg.seq_len, cfg.hidden_dim, cfg.action_pred_steps
    if cache_history:
        frames = {"images": jnp.zeros((n, k, 2 * cfg.num_resampler_query + 2, d), jnp.float32),
                  "state": jnp.zeros((n, k, d), jnp.float32)}
    else:
        s = cfg.image_size
        frames = {"images": jnp.zeros((n, k, 2, s, s, 3), jnp.float32),
                  "state": jnp.zeros((n, k, cfg.state_dim), jnp.float32)}
    return {"lang": jnp.zeros((n, d), jnp.float32), "count": jnp.zeros((n,), jnp.int32), "frames": frames,
            "chunks": jnp.zeros((n, a, a, 7), jnp.float32), "chunk_valid": jnp.zeros((n, a), bool)}


def push(buffer: jax.Array, count: jax.Array, new: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Append `new` (N, ...) to the window `buffer` (N, K, ...) holding `count` (N,) valid frames.

    A world with fewer than K frames writes at index `count`; a full window shifts left by one and writes
    at K - 1. Returns (buffer, count + 1 capped at K); the newest frame sits at index `count' - 1`.
    """
    n, k = buffer.shape[:2]
    full = (count >= k).reshape((n,) + (1,) * (buffer.ndim - 1))
    shifted = jnp.where(full, jnp.roll(buffer, -1, axis=1), buffer)
    index = jnp.minimum(count, k - 1)
    return shifted.at[jnp.arange(n), index].set(new.astype(buffer.dtype)), jnp.minimum(count + 1, k)
