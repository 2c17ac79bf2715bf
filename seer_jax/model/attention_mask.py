"""The Seer token layout and attention-mask rules (reference section 1).

Each timestep is a block of T = num_A + num_B tokens:
  group A (observed): [LANG], [STATE], Q primary-image latents, Q wrist latents, primary [CLS], wrist [CLS]
  group B (readouts): No [FRS] for the primary view, No [FRS] for the wrist view, A [INV]
The sequence is K blocks, timestep-major. Masks are boolean (K*T, K*T), True = the row may attend to the
column. Rules, per timestep i:
  1. block-causal: no row of block i sees a later block; group A is bidirectional inside a block;
  2. readouts are invisible: no row sees block i's [FRS] or [INV] (not even the token itself);
  3. [INV] of block i sees [FRS] of block i (unless `inv_sees_frs` is off: the paper's ablation);
  4. `atten_only_obs`: [INV] of block i sees only block i's image latents and [CLS] tokens and its [FRS]
     (+ block i's [STATE] with `attn_robot_proprio_state`; minus a random `mask_l_obs_ratio` of the
     [FRS], drawn per block and shared by the batch, during pretraining);
  5. `atten_goal` g with `atten_goal_state`: [FRS] of block i < K - g also sees [STATE] of block i + g.
The static part is numpy (testable token by token); the random [FRS] drop takes a JAX key.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from seer_jax.config import ModelConfig


@dataclass(frozen=True)
class TokenLayout:
    """Index ranges inside one timestep block and the block size T."""

    num_latents: int  # Q
    num_frs: int  # No per view
    num_inv: int  # A

    LANG = 0
    STATE = 1

    @property
    def primary(self) -> range:
        return range(2, 2 + self.num_latents)

    @property
    def wrist(self) -> range:
        return range(2 + self.num_latents, 2 + 2 * self.num_latents)

    @property
    def cls_primary(self) -> int:
        return 2 + 2 * self.num_latents

    @property
    def cls_wrist(self) -> int:
        return 3 + 2 * self.num_latents

    @property
    def num_a(self) -> int:
        return 4 + 2 * self.num_latents

    @property
    def frs(self) -> range:
        return range(self.num_a, self.num_a + 2 * self.num_frs)

    @property
    def inv(self) -> range:
        return range(self.num_a + 2 * self.num_frs, self.tokens_per_step)

    @property
    def num_b(self) -> int:
        return 2 * self.num_frs + self.num_inv

    @property
    def tokens_per_step(self) -> int:
        return self.num_a + self.num_b

    def names(self) -> list[str]:
        """Token names of one block, e.g. ['L', 'S', 'Ip0', ..., 'Cp', 'Cw', 'Fp0', ..., 'Fw0', ..., 'A0', ...]."""
        q, no = self.num_latents, self.num_frs
        return (["L", "S"] + [f"Ip{j}" for j in range(q)] + [f"Iw{j}" for j in range(q)] + ["Cp", "Cw"]
                + [f"Fp{j}" for j in range(no)] + [f"Fw{j}" for j in range(no)]
                + [f"A{j}" for j in range(self.num_inv)])


def layout_of(cfg: ModelConfig) -> TokenLayout:
    return TokenLayout(cfg.num_resampler_query, cfg.num_obs_token_per_image, cfg.action_pred_steps)


def build_mask(cfg: ModelConfig, seq_len: int | None = None) -> np.ndarray:
    """The deterministic mask (rules 1-5 without the random [FRS] drop), bool (K*T, K*T)."""
    lay = layout_of(cfg)
    k = cfg.seq_len if seq_len is None else seq_len
    t = lay.tokens_per_step
    n = k * t
    allowed = np.ones((n, n), dtype=bool)
    frs = np.array(lay.frs, dtype=np.int64)
    inv = np.array(lay.inv, dtype=np.int64)
    obs = np.arange(2, lay.num_a)  # image latents and CLS of both views
    for i in range(k):
        s, e = i * t, (i + 1) * t
        allowed[s:e, e:] = False  # 1. block-causal
        allowed[:, s + lay.num_a:e] = False  # 2. readouts invisible
        inv_frs = len(frs) and len(inv) and cfg.inv_sees_frs
        if inv_frs:  # 3. INV sees the current FRS
            allowed[np.ix_(s + inv, s + frs)] = True
        if cfg.atten_only_obs and len(inv):  # 4. INV sees only current observations (+ FRS)
            allowed[s + inv, :] = False
            allowed[np.ix_(s + inv, s + obs)] = True
            if inv_frs:
                allowed[np.ix_(s + inv, s + frs)] = True
            if cfg.attn_robot_proprio_state:
                allowed[s + inv, s + TokenLayout.STATE] = True
        g = cfg.atten_goal
        if g > 0 and cfg.atten_goal_state and i < k - g and len(frs):  # 5. FRS sees the goal state
            allowed[s + frs, (i + g) * t + TokenLayout.STATE] = True
    return allowed


def num_dropped_frs(cfg: ModelConfig) -> int:
    return int(cfg.mask_l_obs_ratio * 2 * cfg.num_obs_token_per_image) if cfg.atten_only_obs and cfg.inv_sees_frs else 0


def sample_mask(cfg: ModelConfig, key: jax.Array) -> jax.Array:
    """The pretraining mask: `build_mask` plus, per block, `int(ratio * 2No)` [FRS] columns drawn uniformly
    without replacement and hidden from that block's [INV] rows. One draw for the whole batch."""
    base = jnp.asarray(build_mask(cfg))
    n_drop = num_dropped_frs(cfg)
    if n_drop == 0:
        return base
    lay = layout_of(cfg)
    k, t, nf = cfg.seq_len, lay.tokens_per_step, 2 * lay.num_frs
    # rank < n_drop of a random permutation per block = a uniform subset without replacement
    ranks = jnp.argsort(jax.random.uniform(key, (k, nf)), axis=-1).argsort(axis=-1)
    keep = ranks >= n_drop  # (K, 2No)
    starts = np.arange(k)[:, None] * t
    rows = (starts + np.array(lay.inv))[:, :, None]  # (K, A, 1)
    cols = (starts + np.array(lay.frs))[:, None, :]  # (K, 1, 2No)
    values = jnp.broadcast_to(keep[:, None, :], (k, lay.num_inv, nf))
    return base.at[rows, cols].set(values)


def mask_for(cfg: ModelConfig, phase: str, train: bool, key: jax.Array | None = None) -> jax.Array:
    """The mask a forward pass uses: random [FRS] drop only when pretraining in training mode."""
    if phase == "pretrain" and train and num_dropped_frs(cfg):
        if key is None:
            raise ValueError("pretraining with mask_l_obs_ratio > 0 needs a key for the random [FRS] drop")
        return sample_mask(cfg, key)
    return jnp.asarray(build_mask(cfg))
