"""The RLDS schema the MJX playtable writes (`seer-jax data build-sim`) and the shipped `sim` spec reads:

  steps/observation/rgb_static, rgb_gripper  Image (S, S, 3) uint8, JPEG
  steps/observation/robot_obs                float32 (7,): EEF xyz, Euler xyz, gripper (+1 open, -1 closed)
  steps/observation/scene_obs                float32 (N,)
  steps/action                               float32 (7,): relative action in [-1, 1], gripper +1 open
  steps/language_instruction                 string ("" for play)
  steps/is_first, is_last, is_terminal       bool
  episode_metadata/{task, variant}           string;  episode_metadata/{episode_id, seed}  int64

Synthetic sets in the same schema (`seer_jax.envs.synthetic`) serve benchmarks and tests. This module
needs TensorFlow Datasets (the data extra), not MuJoCo.
"""

from __future__ import annotations

import numpy as np

from data_pipelines.tf_setup import tfds
from data_pipelines.writer import rlds_features


def playtable_features(image_size: int = 224, scene_dim: int = 8):
    """The playtable's TFDS FeaturesDict, views S x S (`image_size`), scene state of `scene_dim` values."""
    F = tfds.features
    img = F.Image(shape=(image_size, image_size, 3), dtype=np.uint8, encoding_format="jpeg")
    step = {
        "observation": F.FeaturesDict({
            "rgb_static": img, "rgb_gripper": img,
            "robot_obs": F.Tensor(shape=(7,), dtype=np.float32),
            "scene_obs": F.Tensor(shape=(scene_dim,), dtype=np.float32),
        }),
        "action": F.Tensor(shape=(7,), dtype=np.float32),
        "language_instruction": F.Text(),
    }
    meta = {"task": F.Text(), "variant": F.Text(), "episode_id": F.Scalar(dtype=np.int64),
            "seed": F.Scalar(dtype=np.int64)}
    return rlds_features(step, meta)
