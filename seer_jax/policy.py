"""Seer as a per-episode policy over N worlds: history cache, execution modes, gripper, de-normalisation.

The work is split into pure functions and one stateful wrapper:

* `make_step_fn(cfg, ...)` -> `step(params, norm, cache, inputs) -> (outputs, cache)`, a pure function that
  jit, `jax.export` and the server all use. One call handles one control step for N worlds:
    inputs  rgb_static (N, H, W, 3) uint8, rgb_gripper (N, H', W', 3) uint8, state (N, 7|8) float32,
            text (N, E) CLIP text features, reset (N,) bool (True: this observation starts an episode)
    outputs actions (N, 7) executed command: de-normalised arm (6) + gripper +1 open / -1 close,
            chunk (N, A, 7) the newest chunk: de-normalised arm + gripper open probability
  With `cache_history` (default) the cache keeps the already-encoded tokens of the last K frames (image
  tokens after the frozen MAE, resampler and projectors; [STATE] tokens), so a step encodes only the newest
  frame; without it the cache keeps the preprocessed frames and every step re-encodes the window, as the
  reference does. Before K frames are seen, the readout is taken at the newest index: the block-causal mask
  makes the unfilled slots irrelevant. The [LANG] token is computed once per episode from the text
  features given with the episode's first observation (later instructions are ignored, as the reference).
* Execution modes (reference section 6): the first action of the newest chunk (CALVIN), or exponential
  temporal ensembling (LIBERO, real robot): at step t every chunk predicted at t - i (i < A) covers t; they
  are averaged with weights exp(-k j), j = 0 for the oldest, normalised (k = `ensembling_temp`). The arm
  and the gripper probability are averaged; the gripper command is +1 (open) when p > 0.5, else -1.
* De-normalisation is `data_pipelines.normalize.Normalizer.arm_inverse`. All its modes are affine, so
  `norm_arrays` reads it as (scale, offset) once on the host and the graph applies `arm * scale + offset`.
* `Policy` holds the episode state (cache, per-world text features, pending resets) around a step
  function: `reset(done_mask=None)` and `step(obs) -> actions (N, 7)`, obs = {"rgb_static", "rgb_gripper",
  "state", "instruction" (list of N str)}. It is built from (params, config) (`Policy.from_params`), a
  training checkpoint (`Policy.from_checkpoint`) or an export (`Policy.from_export`, which runs the exported
  StableHLO through `seer_jax.serve.runtime` with jax and numpy only).

This module imports the Flax model only inside the functions that build model graphs, so the export
runtime can use `Policy` without Flax.
"""

from __future__ import annotations

import functools
import warnings
from collections import OrderedDict
from typing import Any, Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from data_pipelines.normalize import Normalizer

ACTION_NAMES = ("dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper")
OBS_KEYS = ("rgb_static", "rgb_gripper", "state", "instruction")


class ObservationError(ValueError):
    """An observation is missing a key or has a wrong shape, dtype or value."""


# ---- normalisation ----------------------------------------------------------------------------------------
def normalizer_from_stats(norm_stats: Mapping | None, dataset: str | None = None) -> Normalizer:
    """The `Normalizer` of a checkpoint's `norm_stats`; None gives the identity.

    `norm_stats` is a `Normalizer.metadata()` dict (mode, fixed_scale, action_stats) or the data loader's
    metadata ({"datasets": [{"name", "normalization", ...}, ...]}), from which `dataset` picks the entry
    (required when there are several: a mixture has one normaliser per dataset).
    """
    if norm_stats is None:
        if dataset is not None:
            raise ValueError(f"dataset {dataset!r} was asked for, but there are no normalisation stats")
        return Normalizer("none", (1.0,) * 6)
    entry = dataset_entry(norm_stats, dataset)
    if entry is not None:
        norm_stats = entry.get("normalization") or {}
    elif dataset is not None:
        raise ValueError(f"dataset {dataset!r} was asked for, but the stats describe a single normaliser")
    missing = [k for k in ("mode", "fixed_scale") if k not in norm_stats]
    if missing:
        raise ValueError(f"norm_stats lacks {missing}; expected data_pipelines Normalizer.metadata() "
                         f"(mode, fixed_scale, action_stats), got keys {sorted(norm_stats)}")
    return Normalizer(norm_stats["mode"], tuple(norm_stats["fixed_scale"]), norm_stats.get("action_stats") or None)


def dataset_entry(norm_stats: Mapping | None, dataset: str | None = None) -> Mapping | None:
    """The data loader's metadata entry of `dataset` in a checkpoint's `norm_stats`: its name, normaliser, stats
    and dataset spec ("spec"). With `dataset` None: the only entry, or the first where every entry has the same
    normaliser (several data sets in the same units, e.g. two build-sim sets). None when the stats are a bare
    `Normalizer.metadata()` dict or absent."""
    if norm_stats is None or "datasets" not in norm_stats:
        return None
    entries = list(norm_stats["datasets"])
    names = [e.get("name") for e in entries]
    if dataset is None and len(entries) > 1 and len({_arm_units(e) for e in entries}) == 1:
        return entries[0]
    if dataset is None and len(entries) != 1:
        raise ValueError(f"the normalisation stats describe the datasets {names}; choose one (dataset=...)")
    if dataset is not None and dataset not in names:
        raise ValueError(f"dataset {dataset!r} is not in the normalisation stats; they describe {names}")
    return entries[0 if dataset is None else names.index(dataset)]


def _arm_units(entry: Mapping) -> tuple:
    """What an entry's normaliser makes of a probe of arm values: equal for entries in the same units (a "fixed"
    normaliser ignores its data set's action stats)."""
    probe = np.linspace(-1.0, 1.0, 6, dtype=np.float32)
    return tuple(np.asarray(normalizer_from_stats(entry.get("normalization") or {}).arm_inverse(probe)).tolist())


def norm_arrays(norm_stats: Mapping | None, dataset: str | None = None) -> dict[str, np.ndarray]:
    """{"arm_scale": (6,), "arm_offset": (6,)} with `Normalizer.arm_inverse(x) == x * scale + offset`."""
    normalizer = normalizer_from_stats(norm_stats, dataset)
    inverse = normalizer.arm_inverse
    offset = np.asarray(inverse(np.zeros(6, np.float32)), np.float32)
    scale = np.asarray(inverse(np.ones(6, np.float32)), np.float32) - offset
    probe = np.linspace(-1.0, 1.0, 6, dtype=np.float32)
    if not np.allclose(inverse(probe), probe * scale + offset, rtol=1e-5, atol=1e-6):
        raise ValueError(f"the {normalizer.mode!r} de-normalisation is not affine; the policy graph "
                         f"supports affine modes only")
    return {"arm_scale": scale, "arm_offset": offset}


def warn_if_no_stats(config, norm_stats: Mapping | None, where: str) -> None:
    """Warn when a checkpoint trained on normalised actions carries no stats (its actions stay normalised)."""
    if norm_stats is None and config.data.normalization != "none":
        warnings.warn(f"{where} has no normalisation stats but was trained with normalization="
                      f"{config.data.normalization!r}: the arm actions are left in normalised units", stacklevel=3)


def denormalize_arm(arm: jax.Array, norm: Mapping[str, jax.Array]) -> jax.Array:
    """Normalised arm values (..., 6) -> the dataset's standardized units."""
    return arm * norm["arm_scale"] + norm["arm_offset"]


def gripper_command(prob: jax.Array) -> jax.Array:
    """Open probability -> +1 (open) when p > 0.5, else -1 (close)."""
    return jnp.where(prob > 0.5, 1.0, -1.0).astype(jnp.float32)


def to_command(action: jax.Array, norm: Mapping[str, jax.Array]) -> jax.Array:
    """(..., 7) normalised arm + gripper probability -> executed command (..., 7)."""
    return jnp.concatenate([denormalize_arm(action[..., :6], norm), gripper_command(action[..., 6:7])], axis=-1)


# ---- history buffers and execution modes ------------------------------------------------------------------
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


def ensemble(chunks: jax.Array, valid: jax.Array, temp: float) -> jax.Array:
    """Temporal ensembling. chunks (N, A, A, C): row r is the chunk predicted r steps ago (r = 0 newest);
    valid (N, A) marks the rows predicted in this episode. The action for now is row r's entry r; the valid
    ones are weighted exp(-temp j), j = 0 for the oldest, normalised. Returns (N, C)."""
    a = chunks.shape[1]
    covering = chunks[:, jnp.arange(a), jnp.arange(a)]  # (N, A, C)
    valid = valid.astype(jnp.float32)
    older = jnp.flip(jnp.cumsum(jnp.flip(valid, 1), axis=1), 1) - valid  # valid predictions older than row r
    w = jnp.exp(-temp * older) * valid
    w = w / jnp.sum(w, axis=1, keepdims=True)
    return jnp.sum(w[..., None] * covering, axis=1)


# ---- image preprocessing ----------------------------------------------------------------------------------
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


# ---- the pure step ----------------------------------------------------------------------------------------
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
    return jax.jit(make_text_fn(cfg))


# ---- instructions -----------------------------------------------------------------------------------------
class InstructionEncoder:
    """Instruction strings -> CLIP text features (n, E), from a precomputed table or an encoder, memoised.

    `encode(texts) -> (n, E)` is the tokenizer + text encoder; without it only `table` entries are known.
    """

    def __init__(self, encode: Callable[[list[str]], np.ndarray] | None = None,
                 table: Mapping[str, np.ndarray] | None = None, max_memo: int = 4096):
        self._encode = encode
        self._table = {k: np.asarray(v, np.float32) for k, v in (table or {}).items()}
        self._memo: OrderedDict[str, np.ndarray] = OrderedDict()
        self._max_memo = max_memo

    def known(self) -> list[str]:
        return sorted(self._table)

    def __call__(self, texts: Sequence[str]) -> np.ndarray:
        todo = sorted({t for t in texts if t not in self._table and t not in self._memo})
        if todo:
            if self._encode is None:
                raise ObservationError(
                    f"instruction {todo[0]!r} has no precomputed embedding and this policy has no tokenizer; "
                    f"known instructions: {self.known()}")
            for t, f in zip(todo, np.asarray(self._encode(todo), np.float32)):
                self._memo[t] = f
            while len(self._memo) > self._max_memo:
                self._memo.popitem(last=False)
        return np.stack([self._table[t] if t in self._table else self._memo[t] for t in texts])


def default_tokenizer(texts: Sequence[str]) -> np.ndarray:
    """The project's CLIP tokenizer (`seer_jax.model.tokenizer`), loaded on first use: texts -> (n, 77) int32."""
    from seer_jax.model.tokenizer import load_tokenizer

    return load_tokenizer()(texts)


# ---- the stateful wrapper ---------------------------------------------------------------------------------
class Policy:
    """One episode per world around a pure step function: `reset(done_mask=None)`, `step(obs) -> (N, 7)`.

    step_fn(cache, inputs) -> (outputs, cache) with the inputs/outputs of `make_step_fn` (params bound);
    `image_shapes` fixes the accepted (H, W) per camera (an export's), None accepts any size.
    """

    def __init__(self, step_fn: Callable, cache: Any, instructions: InstructionEncoder, *, num_worlds: int,
                 state_dim: int, text_dim: int, chunk_len: int, temporal_ensembling: bool, ensembling_temp: float,
                 image_shapes: Mapping[str, tuple[int, int]] | None = None):
        self._step_fn, self._cache, self._instructions = step_fn, cache, instructions
        self.num_worlds, self.state_dim, self.text_dim, self.chunk_len = num_worlds, state_dim, text_dim, chunk_len
        self.temporal_ensembling, self.ensembling_temp = temporal_ensembling, ensembling_temp
        self.image_shapes = dict(image_shapes) if image_shapes else None
        self._text = np.zeros((num_worlds, text_dim), np.float32)
        self._text_dev = jnp.array(self._text, copy=True)  # no alias of the buffer mutated on reset
        self._starting = np.ones(num_worlds, bool)
        self.episode_steps = np.zeros(num_worlds, np.int64)

    # ---- constructors ---------------------------------------------------------------------------------------
    @classmethod
    def from_params(cls, params, config, norm_stats: Mapping | None = None, *, num_worlds: int = 1,
                    temporal_ensembling: bool | None = None, ensembling_temp: float | None = None,
                    cache_history: bool = True, tokenizer: Callable | None = default_tokenizer,
                    instruction_features: Mapping[str, np.ndarray] | None = None,
                    image_shapes: Mapping[str, tuple[int, int]] | None = None,
                    norm_dataset: str | None = None) -> "Policy":
        """A jitted Flax policy. `config`: a seer_jax Config (its eval part gives the execution mode unless
        overridden); `tokenizer(texts) -> (n, 77) int32` (None: only `instruction_features` are known);
        `image_shapes` {"rgb_static": (H, W), "rgb_gripper": (H, W)} restricts the accepted camera sizes;
        `norm_dataset` picks the dataset whose normaliser de-normalises (see `normalizer_from_stats`)."""
        cfg = config.model
        te = config.eval.temporal_ensembling if temporal_ensembling is None else temporal_ensembling
        temp = config.eval.ensembling_temp if ensembling_temp is None else ensembling_temp
        step = jitted_step(cfg, cache_history, bool(te), float(temp))
        # all committed to one device, like the step's outputs, so the first and later steps share a compilation
        device = jax.devices()[0]
        params = jax.device_put(params, device)
        norm = jax.device_put(norm_arrays(norm_stats, norm_dataset), device)
        encode = None
        if tokenizer is not None:
            text = jitted_text(cfg)
            encode = lambda texts: np.asarray(text(params, jnp.asarray(tokenizer(texts), jnp.int32)))  # noqa: E731
        cache = jax.device_put(init_cache(cfg, num_worlds, cache_history), device)
        return cls(lambda cache, inputs: step(params, norm, cache, inputs), cache,
                   InstructionEncoder(encode, instruction_features), num_worlds=num_worlds,
                   state_dim=cfg.state_dim, text_dim=cfg.text_embed_dim, chunk_len=cfg.action_pred_steps,
                   temporal_ensembling=te, ensembling_temp=temp, image_shapes=image_shapes)

    @classmethod
    def from_checkpoint(cls, directory, step: int | None = None, **kwargs) -> "Policy":
        """From a training checkpoint (`seer_jax.checkpoint`), with its config and norm stats."""
        from seer_jax.checkpoint import load_checkpoint

        ckpt = load_checkpoint(directory, step)
        warn_if_no_stats(ckpt["config"], ckpt["norm_stats"], str(directory))
        return cls.from_params(ckpt["params"], ckpt["config"], ckpt["norm_stats"], **kwargs)

    @classmethod
    def from_export(cls, directory, num_worlds: int = 1, **kwargs) -> "Policy":
        """From an export directory (`seer-jax export`), running its StableHLO (jax + numpy only)."""
        from seer_jax.serve.runtime import load_export

        return load_export(directory, **kwargs).policy(num_worlds)

    def known_instructions(self) -> list[str]:
        """Instructions with precomputed features (any other needs the tokenizer)."""
        return self._instructions.known()

    # ---- episode API ----------------------------------------------------------------------------------------
    def reset(self, done_mask=None) -> None:
        """Start new episodes at the next step: every world, or those where `done_mask` (N,) is True."""
        if done_mask is None:
            self._starting[:] = True
            return
        mask = np.asarray(done_mask, bool)
        if mask.shape != (self.num_worlds,):
            raise ValueError(f"done_mask must have shape ({self.num_worlds},), got {mask.shape}")
        self._starting |= mask

    def step(self, obs: Mapping[str, Any]) -> np.ndarray:
        """One control step: obs -> executed actions (N, 7) (arm de-normalised, gripper +1 open / -1 close)."""
        return self.infer(obs)["actions"]

    def infer(self, obs: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """Like `step`, returning {"actions": (N, 7), "chunk": (N, A, 7) arm + gripper open probability}."""
        inputs = self._inputs(obs)
        starting = self._starting.copy()
        if starting.any():
            worlds = np.flatnonzero(starting)
            self._text[worlds] = self._instructions([obs["instruction"][i] for i in worlds])
            self._text_dev = jnp.array(self._text, copy=True)  # no alias of the buffer mutated on reset
        inputs = jax.device_put({**inputs, "reset": starting})  # one transfer call for the step's inputs
        inputs["text"] = self._text_dev
        outputs, self._cache = self._step_fn(self._cache, inputs)
        self._starting[:] = False
        self.episode_steps = np.where(starting, 0, self.episode_steps) + 1
        return jax.device_get(outputs)

    def _inputs(self, obs: Mapping[str, Any]) -> dict[str, np.ndarray]:
        if not isinstance(obs, Mapping):
            raise ObservationError(f"an observation is a mapping with keys {OBS_KEYS}, got {type(obs).__name__}")
        missing = [k for k in OBS_KEYS if k not in obs]
        if missing:
            raise ObservationError(f"observation lacks {missing}; expected keys {OBS_KEYS}")
        n = self.num_worlds
        out = {}
        for key in ("rgb_static", "rgb_gripper"):
            img = np.asarray(obs[key])
            want = (n, *self.image_shapes[key], 3) if self.image_shapes else (n, "H", "W", 3)
            if img.ndim != 4 or img.shape[0] != n or img.shape[3] != 3 or (
                    self.image_shapes and img.shape[1:3] != tuple(self.image_shapes[key])):
                raise ObservationError(f"{key} must be uint8 {want}, got shape {img.shape}")
            if img.dtype != np.uint8:
                raise ObservationError(f"{key} must be uint8 {want}, got dtype {img.dtype}")
            out[key] = img
        state = np.asarray(obs["state"])
        if state.shape != (n, self.state_dim) or not np.issubdtype(state.dtype, np.number):
            raise ObservationError(f"state must be numbers ({n}, {self.state_dim}), got {state.dtype} {state.shape}")
        if not np.all(np.isfinite(state)):
            bad = tuple(int(i) for i in np.argwhere(~np.isfinite(state))[0])
            raise ObservationError(f"state has a non-finite value {state[bad]} at (world, dim) {bad}")
        out["state"] = state.astype(np.float32)
        instr = obs["instruction"]
        if isinstance(instr, str) or len(instr) != n or not all(isinstance(t, str) for t in instr):
            raise ObservationError(f"instruction must be a list of {n} strings, got {instr!r:.200}")
        return out
