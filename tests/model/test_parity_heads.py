"""Foresight decoder, action decoder and state encoder vs PyTorch modules written from the reference (2.5, 2.7, 2.8)."""

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from convert.torch_reference import max_rel_error, perturb, seer_trainable
from seer_jax.config import TINY
from seer_jax.convert.seer import action_from_reference, foresight_from_reference, state_from_reference
from seer_jax.convert.shapes import module_shapes
from seer_jax.convert.weights import Weights
from seer_jax.model.heads import ActionDecoder, ForesightDecoder
from seer_jax.model.state_encoder import StateEncoder

CFG = replace(TINY, hidden_dim=64, num_obs_token_per_image=9, decoder_depth=2, decoder_heads=4)


@pytest.fixture(scope="module")
def reference():
    seer = perturb(seer_trainable(CFG))
    return seer, Weights(seer.state_dict(), "SeerTrainable", "test"), module_shapes(CFG, "foresight_decoder")


def test_foresight_decoder(reference):
    seer, w, expected = reference
    params = foresight_from_reference(w, expected)
    c = CFG
    frs = torch.randn(2, 3, 2 * c.num_obs_token_per_image, c.hidden_dim)
    with torch.no_grad():
        want = seer.decode_foresight(frs)  # (B, K, 2, P, 3 p^2)
    dec = ForesightDecoder(c.num_patches, c.patch_dim, c.decoder_depth, c.decoder_heads, c.decoder_mlp_ratio)
    ours = dec.apply({"params": params}, jnp.asarray(frs.numpy()).reshape(12, c.num_obs_token_per_image, -1))
    err = max_rel_error(np.asarray(ours).reshape(want.shape), want)
    print(f"foresight decoder: max rel error {err:.2e}")
    assert err <= 1e-5


def test_action_decoder(reference):
    seer, w, _ = reference
    params = action_from_reference(w, module_shapes(CFG, "action_decoder"))
    h = torch.randn(2, 4, 3, CFG.hidden_dim) * 3  # large enough that tanh and ReLU are exercised
    with torch.no_grad():
        arm, gripper = seer.decode_actions(h)
    ours_arm, logits = ActionDecoder().apply({"params": params}, jnp.asarray(h.numpy()))
    errs = max_rel_error(ours_arm, arm), max_rel_error(jax.nn.sigmoid(logits), gripper)
    print(f"action decoder: max rel error arm {errs[0]:.2e}, gripper {errs[1]:.2e}")
    assert max(errs) <= 1e-5


@pytest.mark.parametrize("gripper_width", [False, True])
def test_state_encoder(reference, gripper_width):
    seer, w, _ = reference
    wc = Weights(seer.state_dict(), "SeerTrainable", "test")  # fresh: each key is taken once per Weights
    params = state_from_reference(wc, module_shapes(replace(CFG, gripper_width=gripper_width), "state_encoder"))
    state = torch.randn(2, 5, 8 if gripper_width else 7)
    if not gripper_width:  # both training {0, 1} and eval {-1, +1} values, plus the 1.0 boundary
        state[..., 6] = torch.tensor([-1.0, 0.0, 0.99, 1.0, 1.5]).repeat(2, 1)
    with torch.no_grad():
        want = seer.encode_state(state, gripper_width)
    ours = StateEncoder(CFG.hidden_dim, gripper_width).apply({"params": params}, jnp.asarray(state.numpy()))
    err = max_rel_error(ours, want)
    print(f"state encoder (gripper_width={gripper_width}): max rel error {err:.2e}")
    assert err <= 1e-5
