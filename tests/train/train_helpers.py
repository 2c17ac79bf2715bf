"""Shared helpers of the training tests."""

import jax
import numpy as np

from seer_jax.model.seer import param_shapes
from seer_jax.train.synthetic import SyntheticSource


def source_factory(num_samples):
    """A `make_source` for `train()`: synthetic pools of `num_samples` windows (validation: another seed)."""
    def make(cfg, split, batch_size, process_index, process_count, seed):
        return SyntheticSource(cfg, batch_size, num_samples=num_samples, seed=seed + (split != "train"),
                               process_index=process_index, process_count=process_count)
    return make


def random_params(model_cfg, seed=0):
    """A parameter tree of `model_cfg`'s shapes with random normal values (numpy; nothing compiled)."""
    shapes = param_shapes(model_cfg)
    rng = np.random.default_rng(seed)
    return jax.tree.map(lambda s: rng.standard_normal(s.shape).astype(s.dtype), shapes)
