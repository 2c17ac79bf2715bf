"""The export format: a directory that runs a Seer policy with jax and numpy only.

Layout of an export directory (`writer.export_policy` writes it, `reader.load_export` reads it;
docs/serving.md describes it):
  manifest.json        format, versions, source, batch sizes, camera shapes, execution mode, param dtype
  config.json          the full seer_jax config (`seer_jax.config.to_json`)
  norm_stats.json      the checkpoint's action normalisation stats (null: identity; manifest norm_dataset
                       names the dataset used when they describe several)
  params.npz           the parameter tree, keys joined by "/"; bfloat16 leaves stored as their uint16 bits
  step_b{B}.jaxexport  `jax.export`-serialised StableHLO of the cached-history control step
                       step(params, norm, cache, inputs) -> (outputs, cache), one per batch size B
  text_encoder.jaxexport  text(params, token_ids (1, 77) int32) -> CLIP text features (1, E)
  tokenizer/           the CLIP BPE file, when one is available (the checkpoint's or the installed one)
  instructions.npz     texts (M,) and their precomputed CLIP features (M, E), from --instructions
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

FORMAT = "seer-jax-export/1"


class ExportError(RuntimeError):
    """An export directory is missing a file or is of another format."""


def step_file(batch_size: int) -> str:
    """The file name of the step exported for `batch_size` worlds."""
    return f"step_b{batch_size}.jaxexport"


def flatten_params(params, bf16: bool = False) -> tuple[dict[str, np.ndarray], str]:
    """{"a/b/kernel": array} of the tree, floating leaves cast to bfloat16 (stored as uint16 bits) with `bf16`.
    Returns it with the manifest's param_dtype."""
    flat = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]:
        key = "/".join(str(p.key) for p in path)
        x = np.asarray(leaf)
        if bf16 and np.issubdtype(x.dtype, np.floating):
            x = np.asarray(jnp.asarray(x, jnp.bfloat16)).view(np.uint16)
        elif x.dtype == jnp.bfloat16:
            raise ValueError(f"parameter {key} is already bfloat16; pass bf16=True to store a bfloat16 export")
        flat[key] = x
    return flat, ("bfloat16" if bf16 else "float32")


def read_params(path: Path, param_dtype: str) -> dict:
    """params.npz ("/"-joined keys) -> the nested parameter dict of numpy arrays."""
    tree: dict = {}
    with np.load(path) as z:
        for key in z.files:
            x = z[key]
            if param_dtype == "bfloat16" and x.dtype == np.uint16:
                x = x.view(jnp.bfloat16)
            node = tree
            *parents, leaf = key.split("/")
            for p in parents:
                node = node.setdefault(p, {})
            node[leaf] = x
    return tree
