"""Seer: tokenize observations -> masked GPT-2 backbone -> [INV] actions and [FRS] foresight.

Shapes (B batch, K history, H = W = image size, P patches, Q latents, No [FRS] per view, A chunk):
  images (B, K, 2, H, W, 3) CLIP-normalised pixels, view 0 primary/static, view 1 wrist
  state (B, K, 7|8); text token ids (B, 77) or precomputed CLIP text features (B, 512)
  -> arm (B, K, A, 6), gripper_logits (B, K, A, 1), foresight (B, K, 2, P, 3 p^2)
The encoders (MAE ViT; CLIP text tower or a learned bag of token embeddings) live in the parameter tree as
`vision_encoder` and `text_encoder`; training freezes those not in `train.train_encoders` by holding them out
of the optimizer (`split_frozen`). The text is encoded once per sample.
The stages are separate methods so a policy can cache per-frame tokens (`encode_images`) across steps, and
training on clips of overlapping windows encodes each clip frame once (`clip_vision_features`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import linen as nn

from seer_contract.batch import clip_windows
from seer_jax.config import CLIP_MEAN, CLIP_STD, ENCODERS, VISION_GELU, ModelConfig
from seer_jax.model import attention_mask
from seer_jax.model.backbone import GPT2Backbone
from seer_jax.model.clip_text import CLIPTextEncoder
from seer_jax.model.heads import ActionDecoder, ForesightDecoder
from seer_jax.model.instruction import BagOfTokens
from seer_jax.model.layers import xavier
from seer_jax.model.resampler import PerceiverResampler
from seer_jax.model.state_encoder import StateEncoder
from seer_jax.model.vit import MAEViT


def clip_normalize(images: jax.Array) -> jax.Array:
    """uint8 (or [0, 255] float) pixels (..., 3) -> CLIP-normalised float32."""
    x = images.astype(jnp.float32) / 255.0
    return (x - jnp.asarray(CLIP_MEAN, jnp.float32)) / jnp.asarray(CLIP_STD, jnp.float32)


class Seer(nn.Module):
    cfg: ModelConfig

    def setup(self):
        c = self.cfg
        vdt, cdt, impl, d = jnp.dtype(c.vision_dtype), jnp.dtype(c.compute_dtype), c.attention_impl, c.hidden_dim
        self.vision_encoder = MAEViT(c.patch_size, c.vit_width, c.vit_depth, c.vit_heads, c.vit_mlp_ratio, impl, vdt,
                                     c.vision_fp8, VISION_GELU[c.vision_gelu])
        if c.text_encoder == "bag_of_tokens":
            self.text_encoder = BagOfTokens(c.text_vocab_size, c.text_context, c.text_embed_dim)
        else:
            self.text_encoder = CLIPTextEncoder(c.text_vocab_size, c.text_context, c.text_width, c.text_layers,
                                                c.text_heads, c.text_embed_dim, impl)
        self.perceiver_resampler = PerceiverResampler(c.num_resampler_query, c.resampler_depth, c.resampler_heads,
                                                      c.resampler_dim_head, c.resampler_ff_mult, impl, cdt)
        dense = lambda name: nn.Dense(d, kernel_init=xavier, name=name)
        self.text_projector = dense("text_projector")
        self.image_primary_projector = dense("image_primary_projector")
        self.image_wrist_projector = dense("image_wrist_projector")
        self.cls_token_primary_projector = dense("cls_token_primary_projector")
        self.cls_token_wrist_projector = dense("cls_token_wrist_projector")
        self.state_encoder = StateEncoder(d, c.gripper_width)
        self.frs_tokens = self.param("frs_tokens", nn.initializers.zeros, (1, 1, 2 * c.num_obs_token_per_image, d))
        self.inv_tokens = self.param("inv_tokens", nn.initializers.zeros, (1, 1, c.action_pred_steps, d))
        self.timestep_embedding = self.param("timestep_embedding", nn.initializers.normal(0.02), (1, c.seq_len, 1, d))
        self.embedding_norm = nn.LayerNorm(epsilon=1e-5)
        self.backbone = GPT2Backbone(c.num_layers, c.num_heads, c.dropout, c.attn_dropout, impl, cdt, c.remat)
        self.action_decoder = ActionDecoder()
        self.foresight_decoder = ForesightDecoder(c.num_patches, c.patch_dim, c.decoder_depth, c.decoder_heads,
                                                  c.decoder_mlp_ratio, impl, cdt, c.remat)

    # ---- per-frame and per-sample encoders ------------------------------------------------------------
    def vision_features(self, images):
        """images (B, K, 2, H, W, 3) -> frozen MAE features (B, K, 2, 1 + P, width): [CLS] then patches."""
        b, k, views, h, w, ch = images.shape
        c = self.cfg
        if views != 2 or h != c.image_size or w != c.image_size or ch != 3:
            raise ValueError(f"images must be (B, K, 2, {c.image_size}, {c.image_size}, 3), got {images.shape}")
        feats = self.vision_encoder(images.reshape(b * k * 2, h, w, ch))
        return feats.reshape(b, k, 2, *feats.shape[1:])

    def clip_vision_features(self, clips, windows_per_clip: int):
        """clips (C, F, 2, H, W, 3) of G = `windows_per_clip` windows each (`seer_contract.batch`), F >= G + K - 1
        -> MAE features of every window's K frames (C G, K, 2, 1 + P, width): each of a clip's first G + K - 1
        frames (those the windows read) runs through the encoder once."""
        k, g = self.cfg.seq_len, windows_per_clip
        if clips.shape[1] < g + k - 1:
            raise ValueError(f"clips of {clips.shape[1]} frames hold no {g} windows of K={k} frames")
        return clip_windows(self.vision_features(clips[:, :g + k - 1]), g, 0, k)

    def encode_vision_features(self, feats):
        """MAE features (B, K, 2, 1 + P, width) -> group-A image tokens (B, K, 2Q + 2, D):
        primary Q latents, wrist Q latents, primary [CLS], wrist [CLS]."""
        b, k, views, n, width = feats.shape
        c = self.cfg
        if views != 2 or n != 1 + c.num_patches or width != c.vit_width:
            raise ValueError(f"vision features must be (B, K, 2, {1 + c.num_patches}, {c.vit_width}), got {feats.shape}")
        feats = feats.astype(jnp.float32)
        latents = self.perceiver_resampler(feats[:, :, :, 1:].reshape(b * k * 2, n - 1, width))
        latents = latents.astype(jnp.float32).reshape(b, k, 2, -1, width)
        cls = feats[:, :, :, 0]
        return jnp.concatenate([
            self.image_primary_projector(latents[:, :, 0]),
            self.image_wrist_projector(latents[:, :, 1]),
            self.cls_token_primary_projector(cls[:, :, 0])[:, :, None],
            self.cls_token_wrist_projector(cls[:, :, 1])[:, :, None],
        ], axis=2)

    def encode_images(self, images):
        """images (B, K, 2, H, W, 3) -> group-A image tokens (B, K, 2Q + 2, D)."""
        return self.encode_vision_features(self.vision_features(images))

    def encode_text(self, text_tokens=None, text_features=None):
        """Token ids (B, 77) or CLIP features (B, 512) -> the [LANG] token (B, D)."""
        if (text_tokens is None) == (text_features is None):
            raise ValueError("pass exactly one of text_tokens (B, 77) and text_features (B, embed_dim)")
        if text_features is None:
            text_features = self.text_encoder(text_tokens)
        return self.text_projector(text_features.astype(jnp.float32))

    def encode_state(self, state):
        """state (B, K, 7|8) -> [STATE] tokens (B, K, D)."""
        return self.state_encoder(state.astype(jnp.float32))

    # ---- backbone and readouts -------------------------------------------------------------------------
    def predict(self, lang, state_tokens, image_tokens, mask=None, deterministic: bool = True, foresight: bool = True):
        """lang (B, D), state_tokens (B, K, D), image_tokens (B, K, 2Q + 2, D) -> readouts.

        `mask` (K T, K T) bool defaults to the config's deterministic mask for this K (K <= seq_len).
        """
        c = self.cfg
        b, k = image_tokens.shape[:2]
        if k > c.seq_len:
            raise ValueError(f"{k} timesteps exceed the model's seq_len {c.seq_len}")
        d = c.hidden_dim
        group_a = jnp.concatenate([
            jnp.broadcast_to(lang[:, None, None, :], (b, k, 1, d)), state_tokens[:, :, None, :], image_tokens], axis=2)
        readouts = jnp.broadcast_to(jnp.concatenate([self.frs_tokens, self.inv_tokens], axis=2),
                                    (b, k, self.frs_tokens.shape[2] + self.inv_tokens.shape[2], d))
        x = jnp.concatenate([group_a, readouts], axis=2) + self.timestep_embedding[:, :k]
        t = x.shape[2]
        x = self.embedding_norm(x.reshape(b, k * t, d))
        if mask is None:
            mask = jnp.asarray(attention_mask.build_mask(c, seq_len=k))
        x = self.backbone(x, mask, deterministic).astype(jnp.float32).reshape(b, k, t, d)
        num_a, num_frs = group_a.shape[2], self.frs_tokens.shape[2]
        arm, gripper_logits = self.action_decoder(x[:, :, num_a + num_frs:])
        out = {"arm": arm, "gripper_logits": gripper_logits}
        if foresight:
            frs = x[:, :, num_a:num_a + num_frs].reshape(b * k * 2, num_frs // 2, d)
            out["foresight"] = self.foresight_decoder(frs).reshape(b, k, 2, c.num_patches, c.patch_dim)
        return out

    def predict_newest(self, lang, state_tokens, image_tokens, newest):
        """Readouts of one timestep per sample, `newest` (B,) int: the [INV] outputs equal `predict`'s at
        that index. Control needs only the newest step, and since no token attends to another step's
        readouts, the sequence keeps group A of every step plus one block of readouts: 181 tokens instead
        of 370 for `seer` at K=10. The mask is the matching sub-mask of the full one, per sample."""
        c = self.cfg
        b, k = image_tokens.shape[:2]
        d = c.hidden_dim
        lay = attention_mask.layout_of(c)
        group_a = jnp.concatenate([
            jnp.broadcast_to(lang[:, None, None, :], (b, k, 1, d)), state_tokens[:, :, None, :], image_tokens], axis=2)
        group_a = (group_a + self.timestep_embedding[:, :k]).reshape(b, k * lay.num_a, d)
        pos = self.timestep_embedding[0, :, 0][newest]  # (B, D)
        readouts = jnp.concatenate([self.frs_tokens, self.inv_tokens], axis=2)[0, 0] + pos[:, None]
        x = self.embedding_norm(jnp.concatenate([group_a, readouts], axis=1))
        t = lay.tokens_per_step
        a_idx = (np.arange(k)[:, None] * t + np.arange(lay.num_a)).reshape(-1)  # group A of every step
        idx = jnp.concatenate([jnp.broadcast_to(jnp.asarray(a_idx), (b, a_idx.size)),
                               newest[:, None] * t + jnp.arange(lay.num_a, t)], axis=1)
        full = jnp.asarray(attention_mask.build_mask(c, seq_len=k))
        mask = full[idx[:, :, None], idx[:, None, :]][:, None]  # (B, 1, L', L')
        x = self.backbone(x, mask, True).astype(jnp.float32)
        arm, gripper_logits = self.action_decoder(x[:, k * lay.num_a + 2 * lay.num_frs:])
        return {"arm": arm, "gripper_logits": gripper_logits}

    def __call__(self, images, state, text_tokens=None, text_features=None, mask=None,
                 deterministic: bool = True, foresight: bool = True, vision_features=None):
        """Pixels `images`, or precomputed MAE `vision_features` (frozen-feature mode) with `images=None`."""
        if (images is None) == (vision_features is None):
            raise ValueError("pass exactly one of images (B, K, 2, H, W, 3) and vision_features (B, K, 2, 1+P, width)")
        frames = images if images is not None else vision_features
        if state.shape[:2] != frames.shape[:2]:
            raise ValueError(f"state {state.shape} and images {frames.shape} disagree on (B, K)")
        lang = self.encode_text(text_tokens, text_features)
        if vision_features is None:
            vision_features = self.vision_features(images)
        image_tokens = self.encode_vision_features(vision_features)
        return self.predict(lang, self.encode_state(state), image_tokens, mask, deterministic, foresight)


def _dummy_inputs(cfg: ModelConfig):
    k, s = cfg.seq_len, cfg.image_size
    return (jnp.zeros((1, k, 2, s, s, 3), jnp.float32), jnp.zeros((1, k, cfg.state_dim), jnp.float32),
            jnp.zeros((1, cfg.text_context), jnp.int32))


def init_params(cfg: ModelConfig, key: jax.Array) -> dict:
    """Random parameters for `cfg` (frozen encoders included), as a plain pytree."""
    images, state, tokens = _dummy_inputs(cfg)
    return jax.jit(Seer(cfg).init)({"params": key}, images, state, text_tokens=tokens)["params"]


def param_shapes(cfg: ModelConfig) -> dict:
    """The parameter tree as `jax.ShapeDtypeStruct`s, without allocating or computing anything."""
    images, state, tokens = _dummy_inputs(cfg)
    return jax.eval_shape(Seer(cfg).init, {"params": jax.random.key(0)}, images, state, text_tokens=tokens)["params"]


def split_frozen(params: dict, frozen: tuple[str, ...] = ENCODERS) -> tuple[dict, dict]:
    """(trainable, frozen) halves of a Seer parameter tree; `frozen` names the held-out modules
    (`TrainConfig.frozen_encoders`; by default both encoders, as the paper)."""
    held = {k: v for k, v in params.items() if k in frozen}
    trainable = {k: v for k, v in params.items() if k not in frozen}
    return trainable, held


def count_params(tree) -> int:
    return int(sum(np.prod(x.shape) for x in jax.tree_util.tree_leaves(tree)))
