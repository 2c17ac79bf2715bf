"""Synthetic RLDS data in the playtable schema (`seer_jax.envs.playtable_schema`), for benchmarks and tests
(`seer-jax bench data`).

Synthetic frames are textured (a smooth random field that drifts with the step, plus sensor noise), so
their JPEGs cost about what camera frames cost to decode; JPEG encoding runs on a thread pool.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
from PIL import Image

from data_pipelines.images import encode_jpeg
from data_pipelines.writer import write_rlds
from seer_jax.envs.playtable_schema import playtable_features


def textured_frames(rng: np.random.Generator, num_steps: int, size: int) -> np.ndarray:
    """(T, S, S, 3) uint8: a smooth random field drifting one pixel per step, plus noise."""
    coarse = rng.uniform(0, 255, (size // 16 + 2, (size + num_steps) // 16 + 2, 3)).astype(np.uint8)
    field = np.asarray(Image.fromarray(coarse).resize((coarse.shape[1] * 16, coarse.shape[0] * 16),
                                                      Image.BICUBIC))
    frames = np.stack([field[:size, t:t + size] for t in range(num_steps)]).astype(np.int16)
    frames += rng.integers(-6, 7, frames.shape, dtype=np.int16)
    return np.clip(frames, 0, 255).astype(np.uint8)


def synthetic_episode(episode_id: int, num_steps: int, image_size: int, seed: int = 0, scene_dim: int = 8,
                      pool: ThreadPoolExecutor | None = None, instruction: str = "do the synthetic task") -> dict:
    """One episode in the playtable schema with textured JPEG frames and smooth random actions."""
    rng = np.random.default_rng([seed, episode_id])
    static, wrist = textured_frames(rng, num_steps, image_size), textured_frames(rng, num_steps, image_size)
    images = list(static) + list(wrist)
    encoded = list(pool.map(encode_jpeg, images)) if pool else [encode_jpeg(x) for x in images]
    actions = np.clip(np.cumsum(rng.normal(0, 0.1, (num_steps, 7)), axis=0), -1, 1).astype(np.float32)
    actions[:, 6] = np.where(np.arange(num_steps) < num_steps // 2, 1.0, -1.0)
    pose = np.cumsum(rng.normal(0, 0.01, (num_steps, 6)), axis=0)
    grip_state = np.concatenate([[1.0], actions[:-1, 6]])
    robot_obs = np.concatenate([pose, grip_state[:, None]], axis=1).astype(np.float32)
    steps = [{
        "observation": {"rgb_static": encoded[t], "rgb_gripper": encoded[num_steps + t],
                        "robot_obs": robot_obs[t], "scene_obs": rng.normal(0, 1, scene_dim).astype(np.float32)},
        "action": actions[t], "language_instruction": instruction,
        "is_first": t == 0, "is_last": t == num_steps - 1, "is_terminal": t == num_steps - 1,
    } for t in range(num_steps)]
    return {"steps": steps, "episode_metadata": {"task": "synthetic", "variant": "bench",
                                                 "episode_id": episode_id, "seed": seed}}


def write_synthetic(out_dir: str, name: str = "synthetic_playtable", num_episodes: int = 64, num_steps: int = 100,
                    image_size: int = 224, seed: int = 0, workers: int | None = None,
                    num_shards: int | None = None) -> str:
    """Write a synthetic playtable-schema RLDS set and return its builder directory."""
    with ThreadPoolExecutor(workers) as pool:
        episodes = (synthetic_episode(i, num_steps, image_size, seed, pool=pool) for i in range(num_episodes))
        return write_rlds(out_dir, name, playtable_features(image_size), episodes, num_shards=num_shards,
                          description=f"synthetic playtable-schema data: {num_episodes} x {num_steps} steps")
