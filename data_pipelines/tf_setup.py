"""Import TensorFlow and TFDS for CPU-only use: TensorFlow must never take a GPU (JAX owns it).

Every module of `data_pipelines` imports `tf` and `tfds` from here, so the GPU is hidden from TensorFlow
before it can initialise CUDA, whatever order the caller imports things in.
"""

from __future__ import annotations

import os

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

try:
    import tensorflow as tf
    import tensorflow_datasets as tfds
except ModuleNotFoundError as e:  # pragma: no cover - depends on the install
    raise ModuleNotFoundError(
        f"data_pipelines needs '{e.name}' (CPU-only TensorFlow and tensorflow-datasets): "
        f"pip install 'seer-jax[data]'", name=e.name) from e

try:
    tf.config.set_visible_devices([], "GPU")
except RuntimeError:  # TensorFlow already initialised its devices; check that it holds no GPU.
    if tf.config.get_visible_devices("GPU"):
        raise RuntimeError("TensorFlow was initialised with a visible GPU before data_pipelines was imported; "
                           "import data_pipelines (or call tf.config.set_visible_devices([], 'GPU')) first")

__all__ = ["tf", "tfds"]
