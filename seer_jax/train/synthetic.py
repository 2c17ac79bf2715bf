"""A deterministic in-memory data source with the pipeline batch schema (tests, smoke runs, benchmarks).

Batch (per host, b = batch size):
  frames uint8 (b, L, 2, H, W, 3), frame_mask bool (b, L), state float32 (b, L, 7|8),
  actions float32 (b, K', A, 7) with the gripper target in {0, 1}, action_mask bool (b, K', A),
  instruction str (b,)
A pool of `num_samples` windows is generated once from `seed`: a coloured square moving at a constant
velocity in each view, the state tracks its position and the arm actions are the velocity, so the data can
be fitted. Epochs visit the pool in a seeded permutation; `state()`/`restore()` give and set the position,
like the data pipelines' iterators.
"""

from __future__ import annotations

import numpy as np

from seer_jax.config import Config

INSTRUCTIONS = ("push the red block left", "open the drawer", "lift the blue block", "turn on the lamp")


def make_pool(cfg: Config, num_samples: int, seed: int) -> dict[str, np.ndarray]:
    m, d = cfg.model, cfg.data
    L, kp, a, s = d.window, m.supervised_steps, m.action_pred_steps, m.image_size
    rng = np.random.default_rng(seed)
    side = max(s // 4, 2)
    start = rng.uniform(0.1, 0.5, (num_samples, 2, 2))  # (sample, view, xy) in image fractions
    vel = rng.uniform(-0.05, 0.05, (num_samples, 2))
    colour = rng.integers(60, 255, (num_samples, 2, 3), dtype=np.int64)
    t = np.arange(L)
    pos = np.clip(start[:, None] + vel[:, None, None] * t[None, :, None, None], 0.0, 0.7)  # (N, L, 2, 2)
    px = (pos * (s - side)).astype(np.int64)
    frames = np.full((num_samples, L, 2, s, s, 3), 20, np.uint8)
    for i in range(num_samples):
        for j in range(L):
            for v in range(2):
                x, y = px[i, j, v]
                frames[i, j, v, y:y + side, x:x + side] = colour[i, v]
    gripper = (rng.random(num_samples) < 0.5).astype(np.float32)
    state = np.zeros((num_samples, L, m.state_dim), np.float32)
    state[:, :, :2] = pos[:, :, 0]
    state[:, :, 6] = 2 * gripper[:, None] - 1
    if m.state_dim == 8:
        state[:, :, 7] = gripper[:, None]
    actions = np.zeros((num_samples, kp, a, 7), np.float32)
    actions[..., :2] = vel[:, None, None] * 10.0
    actions[..., 2] = np.tanh(start[:, 0, :1] - 0.3)[:, None]
    actions[..., 6] = gripper[:, None, None]
    return {
        "frames": frames,
        "frame_mask": np.ones((num_samples, L), bool),
        "state": state,
        "actions": actions,
        "action_mask": np.ones((num_samples, kp, a), bool),
        "instruction": np.array([INSTRUCTIONS[i % len(INSTRUCTIONS)] for i in range(num_samples)]),
    }


class SyntheticSource:
    """Per-host batches of `batch_size` from a pool of `num_samples` windows; process p of n takes its slice
    of each global batch of `batch_size * n` samples."""

    def __init__(self, cfg: Config, batch_size: int, *, num_samples: int = 64, seed: int = 0,
                 process_index: int = 0, process_count: int = 1):
        if batch_size < 1 or num_samples < 1:
            raise ValueError(f"batch_size ({batch_size}) and num_samples ({num_samples}) must be positive")
        self.pool = make_pool(cfg, num_samples, seed)
        self.batch_size, self.seed = batch_size, seed
        self.process_index, self.process_count = process_index, process_count
        self.position = 0  # batches consumed

    def _indices(self, position: int) -> np.ndarray:
        n = len(self.pool["frames"])
        g = self.batch_size * self.process_count
        start = position * g + self.process_index * self.batch_size
        flat = np.arange(start, start + self.batch_size)
        epochs, offsets = np.divmod(flat, n)
        perms = {e: np.random.default_rng((self.seed, int(e))).permutation(n) for e in np.unique(epochs)}
        return np.array([perms[e][o] for e, o in zip(epochs, offsets)])

    def __iter__(self):
        return self

    def __next__(self) -> dict[str, np.ndarray]:
        idx = self._indices(self.position)
        self.position += 1
        return {k: v[idx] for k, v in self.pool.items()}

    def state(self) -> dict:
        return {"position": self.position}

    def restore(self, state: dict) -> None:
        self.position = int(state["position"])
