"""Import TensorFlow and TFDS for CPU-only use: TensorFlow must never take a GPU (JAX owns it).

Every module of `data_pipelines` imports `tf` and `tfds` from here, so the GPU is hidden from TensorFlow
before it can initialise CUDA, whatever order the caller imports things in.

TensorFlow's C++ log shows errors only: TF_CPP_MIN_LOG_LEVEL unset or 1 becomes 2 (0 and 3 are kept). 1 is
what `import jax` sets when it is unset, and it lets through tf.data's "SEVERE STARVATION" warning each time
a slow training step leaves a prefetched batch waiting. oneDNN's custom CPU kernels are off unless
TF_ENABLE_ONEDNN_OPTS says otherwise: the pipeline runs none of the ops they speed up, and when on they
announce themselves on every import.
"""

from __future__ import annotations

import os

if os.environ.get("TF_CPP_MIN_LOG_LEVEL", "1") == "1":  # unset, or JAX's default
    os.environ["TF_CPP_MIN_LOG_LEVEL"] = "2"
os.environ.setdefault("TF_ENABLE_ONEDNN_OPTS", "0")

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
