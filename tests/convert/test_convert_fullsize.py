"""One full-size conversion: MAE ViT-B/16 + CLIP ViT-B/32 text (fp16 TorchScript, as OpenAI ships it) + a Seer
reference checkpoint with the keys and shapes of reference section 7.3, timed (< 60 s on the 2-core CPU)."""

import time

import jax
import numpy as np
import pytest
import torch

from convert.torch_reference import MAEEncoder, OpenAICLIPText, reference_checkpoint, seer_trainable
from seer_jax.config import get_preset
from seer_jax.convert.output import save_converted
from seer_jax.convert.seer import convert_seer
from seer_jax.model.seer import count_params, param_shapes

pytest.importorskip("transformers")

# Reference section 7.3, Seer D=384, K=10 (keys without `module.`; i over 24 blocks, j over 2 decoder blocks).
SECTION_7_3 = {
    "text_projector.weight": (384, 512), "arm_state_encoder.weight": (384, 6), "gripper_state_encoder.weight": (384, 2),
    "state_projector.weight": (384, 768), "perceiver_resampler.latents": (6, 768),
    "perceiver_resampler.layers.0.0.to_q.weight": (512, 768), "perceiver_resampler.layers.2.0.to_kv.weight": (1024, 768),
    "perceiver_resampler.layers.1.0.to_out.weight": (768, 512), "perceiver_resampler.layers.2.1.1.weight": (3072, 768),
    "perceiver_resampler.layers.0.1.3.weight": (768, 3072), "image_primary_projector.weight": (384, 768),
    "cls_token_wrist_projector.weight": (384, 768), "action_pred_token": (1, 1, 3, 384), "obs_tokens": (1, 1, 18, 384),
    "transformer_backbone_position_embedding": (1, 10, 1, 384),
    "transformer_backbone.h.23.attn.c_attn.weight": (384, 1152), "transformer_backbone.h.0.attn.c_proj.weight": (384, 384),
    "transformer_backbone.h.5.mlp.c_fc.weight": (384, 1536), "transformer_backbone.h.5.mlp.c_proj.weight": (1536, 384),
    "action_decoder.0.weight": (192, 384), "action_decoder.2.weight": (192, 192), "arm_action_decoder.0.weight": (6, 192),
    "gripper_action_decoder.0.weight": (1, 192), "mask_token": (1, 1, 384),
    "image_decoder_obs_pred_projector.weight": (384, 384), "image_decoder.1.attn.qkv.weight": (1152, 384),
    "image_decoder.0.mlp.fc1.weight": (1536, 384), "image_decoder_pred.weight": (768, 384),
}
GROUPS_7_3 = {"text_projector", "arm_state_encoder", "gripper_state_encoder", "state_projector", "action_pose_encoder",
              "action_gripper_position_encoder", "action_projector", "perceiver_resampler", "image_primary_projector",
              "image_wrist_projector", "cls_token_primary_projector", "cls_token_wrist_projector", "action_pred_token",
              "obs_tokens", "embedding_layer_norm", "transformer_backbone_position_embedding", "transformer_backbone",
              "action_decoder", "arm_action_decoder", "gripper_action_decoder", "recon_state_decoder",
              "recon_arm_state_decoder", "recon_gripper_state_decoder", "mask_token", "image_decoder_obs_pred_projector",
              "image_decoder", "image_decoder_norm", "image_decoder_pred"}


def test_full_size_conversion_under_a_minute(tmp_path):
    cfg = get_preset("seer")
    m = cfg.model
    seer = seer_trainable(m)
    state = seer.state_dict()
    assert {k.split(".")[0] for k in state} == GROUPS_7_3
    for key, shape in SECTION_7_3.items():
        assert tuple(state[key].shape) == shape, key
    assert len([k for k in state if k.startswith("transformer_backbone.h.") and k.endswith("ln_1.weight")]) == 24
    trainable = sum(v.numel() for v in state.values())
    assert trainable == 67_689_614  # reference section 8, dead modules included
    torch.save(reference_checkpoint(seer), tmp_path / "4.pth")
    vision = MAEEncoder(224, 16, 768, 12, 12)
    torch.save({"model": vision.state_dict()}, tmp_path / "mae_pretrain_vit_base.pth")
    text = OpenAICLIPText(49408, 77, 512, 12, 512).half()
    torch.jit.script(text).save(str(tmp_path / "ViT-B-32.pt"))

    start = time.perf_counter()
    conv = convert_seer(tmp_path / "4.pth", m, mae=tmp_path / "mae_pretrain_vit_base.pth",
                        clip=tmp_path / "ViT-B-32.pt")
    save_converted(tmp_path / "out", conv.params, cfg, conv.report, conv.extras["merges"])
    seconds = time.perf_counter() - start
    print(f"full-size MAE ViT-B + CLIP text + Seer conversion: {seconds:.1f} s")
    assert seconds < 60

    shapes = param_shapes(m)
    assert count_params({k: v for k, v in shapes.items() if k not in ("vision_encoder", "text_encoder")}) == \
        trainable - 299_136 - 112_327  # minus the dead action encoder and recon-state decoder (section 8)
    jax.tree.map(lambda a, s: np.testing.assert_equal(np.shape(a), s.shape), conv.params, shapes)
    from seer_jax.checkpoint import load_checkpoint

    p = load_checkpoint(tmp_path / "out")["params"]
    np.testing.assert_array_equal(p["backbone"]["h_23"]["attn"]["qkv"]["kernel"],
                                  state["transformer_backbone.h.23.attn.c_attn.weight"].numpy())
    np.testing.assert_array_equal(p["vision_encoder"]["blocks_11"]["attn"]["qkv"]["kernel"],
                                  vision.blocks[11].attn.qkv.weight.detach().numpy().T)
    np.testing.assert_array_equal(p["text_encoder"]["resblocks_11"]["attn"]["qkv"]["kernel"],
                                  text.transformer.resblocks[11].attn.in_proj_weight.detach().float().numpy().T)
