"""Perceiver resampler vs a PyTorch module written from the reference description (section 2.3), fp32."""

from dataclasses import replace

import jax.numpy as jnp
import torch

from convert.torch_reference import PerceiverResampler as TorchResampler
from convert.torch_reference import max_rel_error, perturb
from seer_jax.config import TINY
from seer_jax.convert.seer import resampler_from_reference
from seer_jax.convert.shapes import module_shapes
from seer_jax.convert.weights import Weights
from seer_jax.model.resampler import PerceiverResampler

CFG = replace(TINY, vit_width=64, num_resampler_query=3, resampler_depth=2, resampler_heads=4, resampler_dim_head=16)


def test_resampler_matches_reference_description():
    torch.manual_seed(0)
    c = CFG
    ref = perturb(TorchResampler(c.vit_width, c.resampler_depth, c.resampler_heads, c.resampler_dim_head,
                                 c.num_resampler_query).eval())
    w = Weights(ref.state_dict(), "resampler", "test")
    params = resampler_from_reference(w, module_shapes(c, "perceiver_resampler"), prefix="")
    w.finish()
    media = torch.randn(5, 16, c.vit_width)
    with torch.no_grad():
        want = ref(media)
    ours = PerceiverResampler(c.num_resampler_query, c.resampler_depth, c.resampler_heads, c.resampler_dim_head,
                              c.resampler_ff_mult).apply({"params": params}, jnp.asarray(media.numpy()))
    err = max_rel_error(ours, want)
    print(f"perceiver resampler: max rel error {err:.2e}")
    assert err <= 1e-5
