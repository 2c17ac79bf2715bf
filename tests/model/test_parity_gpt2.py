"""GPT-2 backbone (blocks + ln_f) vs transformers' GPT2Block stack under the Seer mask: their weights, our forward.

transformers' eager GPT-2 attention adds the mask it is given and applies no causal mask of its own, so the
blocks are compared whole, with the reference's additive mask (0 allowed, -inf blocked).
"""

from dataclasses import replace

import jax.numpy as jnp
import pytest
import torch

from convert.torch_reference import GPT2Stack, additive, max_rel_error, perturb
from seer_jax.config import PRETRAIN_FLAGS, TINY
from seer_jax.convert.seer import gpt2_from_hf
from seer_jax.convert.shapes import module_shapes
from seer_jax.convert.weights import Weights
from seer_jax.model.attention_mask import build_mask
from seer_jax.model.backbone import GPT2Backbone

pytest.importorskip("transformers")

CFG = replace(TINY, hidden_dim=64, num_layers=3, num_heads=4, seq_len=6)


@pytest.mark.parametrize("flags", [{}, dict(PRETRAIN_FLAGS, atten_goal=2)], ids=["finetune", "pretrain"])
def test_gpt2_blocks_match_under_seer_mask(flags):
    cfg = replace(CFG, **flags)
    torch.manual_seed(0)
    ref = perturb(GPT2Stack(cfg.hidden_dim, cfg.num_layers, cfg.num_heads).eval())
    w = Weights(ref.state_dict(), "GPT2 blocks", "test")
    params = gpt2_from_hf(w, module_shapes(cfg, "backbone"), prefix="")
    w.finish()
    mask = build_mask(cfg, seq_len=cfg.seq_len)
    x = torch.randn(2, mask.shape[0], cfg.hidden_dim)
    with torch.no_grad():
        want = ref(x, additive(mask))
    ours = GPT2Backbone(cfg.num_layers, cfg.num_heads).apply({"params": params}, jnp.asarray(x.numpy()),
                                                              jnp.asarray(mask), deterministic=True)
    err = max_rel_error(ours, want)
    print(f"GPT-2 stack ({'pretrain' if flags else 'finetune'} mask): max rel error {err:.2e}")
    assert err <= 1e-5
    # The mask matters: without it the outputs differ, so the comparison above exercised it.
    with torch.no_grad():
        unmasked = ref(x, torch.zeros_like(additive(mask)))
    assert max_rel_error(ours, unmasked) > 1e-3
