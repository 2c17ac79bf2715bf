"""The pure control step, and the text encoder, as functions that jit, `jax.export` and the server all use.

`make_step_fn(cfg, ...)` -> `step(params, norm, cache, inputs) -> (outputs, cache)`. One call handles one
control step for N worlds:
  inputs  rgb_static (N, H, W, 3) uint8, rgb_gripper (N, H', W', 3) uint8, state (N, 7|8) float32,
          text (N, E) CLIP text features, reset (N,) bool (True: this observation starts an episode)
  outputs actions (N, 7) executed command: de-normalised arm (6) + gripper +1 open / -1 close,
          chunk (N, A, 7) the newest chunk: de-normalised arm + gripper open probability
`norm` is `norm_arrays(...)`, `cache` is `init_cache(...)` (see `seer_jax.policy.cache`). Before K frames
are seen, the readout is taken at the newest index: the block-causal mask makes the unfilled slots
irrelevant. The [LANG] token is computed once per episode from the text features given with the episode's
first observation (later instructions are ignored, as the reference).

The Flax model is imported only inside the functions that build model graphs, so code that runs an exported
step (`seer_jax.export.reader`) can import this package without Flax.
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp

from seer_jax.policy.cache import push
from seer_jax.policy.execution import ensemble, to_command
from seer_jax.policy.images import preprocess_images
from seer_jax.policy.normalization import denormalize_arm


def make_step_fn(cfg, *, cache_history: bool = True, temporal_ensembling: bool = False,
                 ensembling_temp: float = 0.01) -> Callable:
    """The pure control step for ModelConfig `cfg`: step(params, norm, cache, inputs) -> (outputs, cache)."""
    from seer_jax.model.seer import Seer

    model = Seer(cfg)

    def forward(m, lang_features, new_ep, old_lang, count, frames, static, gripper, state):
        lang = jnp.where(new_ep[:, None], m.encode_text(text_features=lang_features), old_lang)
        images = jnp.stack([preprocess_images(static, cfg.image_size),
                            preprocess_images(gripper, cfg.image_size)], axis=1)[:, None]  # (N, 1, 2, S, S, 3)
        if cache_history:
            new_images, new_state = m.encode_images(images)[:, 0], m.encode_state(state[:, None])[:, 0]
        else:
            new_images, new_state = images[:, 0], state
        buf_images, new_count = push(frames["images"], count, new_images)
        buf_state, _ = push(frames["state"], count, new_state)
        if cache_history:
            image_tokens, state_tokens = buf_images, buf_state
        else:
            image_tokens, state_tokens = m.encode_images(buf_images), m.encode_state(buf_state)
        out = m.predict_newest(lang, state_tokens, image_tokens, new_count - 1)  # readouts of the newest step
        arm = out["arm"]  # (N, A, 6)
        prob = jax.nn.sigmoid(out["gripper_logits"].astype(jnp.float32))  # (N, A, 1)
        return lang, new_count, {"images": buf_images, "state": buf_state}, jnp.concatenate([arm, prob], -1)

    def step(params, norm, cache, inputs):
        n = inputs["state"].shape[0]
        new_ep = inputs["reset"] | (cache["count"] == 0)
        count = jnp.where(new_ep, 0, cache["count"])
        lang, count, frames, chunk = model.apply(
            {"params": params}, inputs["text"], new_ep, cache["lang"], count, cache["frames"],
            inputs["rgb_static"], inputs["rgb_gripper"], inputs["state"].astype(jnp.float32), method=forward)
        valid = cache["chunk_valid"] & ~new_ep[:, None]
        chunks = jnp.concatenate([chunk[:, None], cache["chunks"][:, :-1]], axis=1)
        valid = jnp.concatenate([jnp.ones((n, 1), bool), valid[:, :-1]], axis=1)
        action = ensemble(chunks, valid, ensembling_temp) if temporal_ensembling else chunk[:, 0]
        outputs = {"actions": to_command(action, norm),
                   "chunk": jnp.concatenate([denormalize_arm(chunk[..., :6], norm), chunk[..., 6:]], -1)}
        return outputs, {"lang": lang, "count": count, "frames": frames, "chunks": chunks, "chunk_valid": valid}

    return step


def make_text_fn(cfg) -> Callable:
    """text(params, token_ids (B, 77) int32) -> CLIP text features (B, E), the frozen encoder's output."""
    from seer_jax.model.seer import Seer

    model = Seer(cfg)
    return lambda params, tokens: model.apply({"params": params}, tokens, method=lambda m, t: m.text_encoder(t))


@functools.lru_cache(maxsize=32)
def jitted_step(cfg, cache_history: bool, temporal_ensembling: bool, ensembling_temp: float) -> Callable:
    """`jax.jit(make_step_fn(...))`, one per setting, so policies of one model share compilations."""
    return jax.jit(make_step_fn(cfg, cache_history=cache_history, temporal_ensembling=temporal_ensembling,
                                ensembling_temp=ensembling_temp))


@functools.lru_cache(maxsize=32)
def jitted_text(cfg) -> Callable:
    """`jax.jit(make_text_fn(cfg))`, one per model config."""
    return jax.jit(make_text_fn(cfg))
