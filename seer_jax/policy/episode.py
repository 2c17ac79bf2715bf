"""`Policy`: one episode per world around a pure step function, the object eval and the server drive.

  policy = Policy.from_checkpoint("runs/calvin/checkpoints", num_worlds=N)   # or Policy.from_params(...)
  policy.reset(done_mask=None); actions = policy.step(obs)                    # obs: seer_contract.observation

It holds the episode state (the step's cache, per-world text features, pending resets). An export builds
the same object around its deserialised step (`seer_jax.export.reader.Export.policy`).
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from seer_jax.policy.cache import init_cache
from seer_jax.policy.instructions import InstructionEncoder, default_tokenizer
from seer_jax.policy.normalization import norm_arrays, warn_if_no_stats
from seer_contract.observation import check_observation
from seer_jax.policy.step import jitted_step, jitted_text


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
        `norm_dataset` picks the dataset whose normaliser de-normalises (see `seer_contract.norm_stats.NormStats.entry`)."""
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
        inputs = check_observation(obs, self.num_worlds, self.state_dim, self.image_shapes)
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
