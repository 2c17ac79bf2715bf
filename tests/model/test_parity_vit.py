"""MAE ViT encoder vs transformers' ViTMAEModel (mask ratio 0), same random weights, float32 on the CPU."""

import jax.numpy as jnp
import numpy as np
import pytest
import torch

from convert.torch_reference import max_rel_error, perturb, sincos_table
from seer_jax.convert.mae import vit_from_hf
from seer_jax.convert.shapes import module_shapes
from seer_jax.convert.weights import Weights
from seer_jax.model.vit import MAEViT

transformers = pytest.importorskip("transformers")

WIDTH, DEPTH, HEADS, IMAGE, PATCH = 64, 2, 4, 32, 8


def set_mae_positions(hf) -> None:
    """Write MAE's fixed table into a ViTMAEModel (transformers 5.27 leaves it at zeros when built from a config)."""
    table = np.concatenate([np.zeros((1, WIDTH), np.float32), sincos_table(WIDTH, IMAGE // PATCH)])
    with torch.no_grad():
        hf.embeddings.position_embeddings.copy_(torch.from_numpy(table)[None])


@pytest.fixture(scope="module")
def pair():
    from dataclasses import replace

    from seer_jax.config import TINY

    torch.manual_seed(0)
    config = transformers.ViTMAEConfig(hidden_size=WIDTH, num_hidden_layers=DEPTH, num_attention_heads=HEADS,
                                       intermediate_size=4 * WIDTH, image_size=IMAGE, patch_size=PATCH,
                                       mask_ratio=0.0, layer_norm_eps=1e-6)  # the original MAE's eps
    hf = perturb(transformers.ViTMAEModel(config).eval())
    set_mae_positions(hf)
    cfg = replace(TINY, vit_width=WIDTH, vit_depth=DEPTH, vit_heads=HEADS, image_size=IMAGE, patch_size=PATCH,
                  vision_dtype="float32")
    w = Weights(hf.state_dict(), "ViTMAEModel", "test")
    params = vit_from_hf(w, module_shapes(cfg, "vision_encoder"))
    w.finish()
    ours = MAEViT(PATCH, WIDTH, DEPTH, HEADS, dtype=jnp.float32)
    images = torch.randn(3, 3, IMAGE, IMAGE)
    out = np.asarray(ours.apply({"params": params}, jnp.asarray(images.permute(0, 2, 3, 1).numpy())))
    return hf, images, out


def test_vit_matches_vitmae_in_identity_patch_order(pair):
    hf, images, out = pair
    num_patches = (IMAGE // PATCH) ** 2
    noise = torch.arange(num_patches, dtype=torch.float32).expand(images.shape[0], -1)  # argsort = identity
    with torch.no_grad():
        ref = hf(images, noise=noise).last_hidden_state
    err = max_rel_error(out, ref)
    print(f"ViT vs ViTMAEModel (identity order): max rel error {err:.2e}")
    assert err <= 1e-5


def test_vit_matches_vitmae_up_to_its_patch_shuffle(pair):
    """HF shuffles the patches even at ratio 0; undo its permutation with `ids_restore` and compare."""
    hf, images, out = pair
    torch.manual_seed(1)
    with torch.no_grad():
        res = hf(images)
    ids = res.ids_restore
    assert not torch.equal(ids, torch.arange(ids.shape[1]).expand_as(ids)), "the shuffle should not be the identity"
    patches = torch.gather(res.last_hidden_state[:, 1:], 1, ids[..., None].expand(-1, -1, WIDTH))
    ref = torch.cat([res.last_hidden_state[:, :1], patches], dim=1)
    assert max_rel_error(out, ref) <= 1e-5
