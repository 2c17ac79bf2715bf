"""CLIP text encoder vs transformers' CLIPTextModelWithProjection (`text_embeds`), same random weights, fp32."""

import jax.numpy as jnp
import numpy as np
import pytest
import torch

from convert.torch_reference import max_rel_error, perturb
from seer_jax.convert.clip import text_from_hf
from seer_jax.convert.weights import Weights
from seer_jax.model.clip_text import CLIPTextEncoder

transformers = pytest.importorskip("transformers")

WIDTH, LAYERS, HEADS, EMBED = 128, 2, 4, 64


def token_batch(rng: np.random.Generator, n: int = 4) -> np.ndarray:
    """OpenAI-style ids: SOT, random BPE ids, EOT (the largest id), zeros; lengths vary, one fills all 77."""
    ids = np.zeros((n, 77), np.int64)
    for row, length in enumerate([3, 20, 50, 75][:n]):
        ids[row, 0] = 49406
        ids[row, 1:length + 1] = rng.integers(1, 49406, length)
        ids[row, length + 1] = 49407
    return ids


def test_clip_text_matches_text_embeds():
    torch.manual_seed(0)
    config = transformers.CLIPTextConfig(hidden_size=WIDTH, intermediate_size=4 * WIDTH, num_hidden_layers=LAYERS,
                                         num_attention_heads=HEADS, projection_dim=EMBED)
    hf = perturb(transformers.CLIPTextModelWithProjection(config).eval())
    expected = _expected()
    w = Weights(hf.state_dict(), "CLIPTextModelWithProjection", "test")
    params = text_from_hf(w, expected)
    w.finish()
    ids = token_batch(np.random.default_rng(0))
    with torch.no_grad():
        ref = hf(input_ids=torch.from_numpy(ids)).text_embeds
    ours = CLIPTextEncoder(49408, 77, WIDTH, LAYERS, HEADS, EMBED).apply({"params": params}, jnp.asarray(ids, jnp.int32))
    err = max_rel_error(ours, ref)
    print(f"CLIP text vs CLIPTextModelWithProjection.text_embeds: max rel error {err:.2e}")
    assert err <= 1e-5


def _expected():
    from dataclasses import replace

    from seer_jax.config import TINY
    from seer_jax.convert.shapes import module_shapes

    cfg = replace(TINY, text_width=WIDTH, text_layers=LAYERS, text_heads=HEADS, text_embed_dim=EMBED)
    return module_shapes(cfg, "text_encoder")
