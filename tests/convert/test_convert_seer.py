"""`convert seer`: a reference training checkpoint + MAE + CLIP -> a complete seer-jax checkpoint.

The checkpoint is built from `SeerTrainable`, whose state dict has exactly the reference's trainable keys
(section 7.3); the converted model is compared with the PyTorch reference module by module and end to end.
"""

from dataclasses import fields, replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch
from flax import linen as nn

from convert.torch_reference import additive, max_rel_error, perturb, reference_checkpoint, small_config, torch_models
from seer_jax.config import TINY
from seer_jax.convert.seer import convert_seer
from seer_jax.convert.weights import ConversionError
from seer_jax.model.attention_mask import build_mask
from seer_jax.model.backbone import GPT2Backbone
from seer_jax.model.clip_text import CLIPTextEncoder
from seer_jax.model.resampler import PerceiverResampler
from seer_jax.model.seer import Seer
from seer_jax.model.tokenizer import load_tokenizer
from seer_jax.model.vit import MAEViT

pytest.importorskip("transformers")

CFG = small_config()
# The CLI spelling of CFG: the `tiny` preset plus the fields that differ.
SETS = [a for f in fields(CFG) if getattr(CFG, f.name) != getattr(TINY, f.name)
        for a in ("--set", f"model.{f.name}={getattr(CFG, f.name)}")]


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    seer, vision, text = torch_models(CFG)
    for m in (seer, vision, text):
        perturb(m)
    d = tmp_path_factory.mktemp("sources")
    torch.save(reference_checkpoint(seer), d / "4.pth")
    torch.save({"model": vision.state_dict()}, d / "mae.pth")
    torch.jit.script(text).save(str(d / "ViT-B-32.pt"))
    return {"seer": seer, "vision": vision, "text": text, "dir": d}


@pytest.fixture(scope="module")
def converted(sources):
    d = sources["dir"]
    return convert_seer(d / "4.pth", CFG, mae=d / "mae.pth", clip=d / "ViT-B-32.pt")


@pytest.fixture(scope="module")
def inputs():
    rng = np.random.default_rng(0)
    b, k, s = 2, CFG.seq_len, CFG.image_size
    images = rng.standard_normal((b, k, 2, s, s, 3)).astype(np.float32)
    state = rng.standard_normal((b, k, 7)).astype(np.float32)
    state[..., 6] = rng.integers(0, 2, (b, k)) * 2 - 1
    tokens = load_tokenizer()(["pick up the red block", "slide the door to the left"])
    return images, state, tokens


def test_end_to_end_forward_parity(sources, converted, inputs):
    images, state, tokens = inputs
    ours = Seer(CFG).apply({"params": converted.params}, jnp.asarray(images), jnp.asarray(state),
                           text_tokens=jnp.asarray(tokens))
    mask = additive(build_mask(CFG, seq_len=CFG.seq_len))
    with torch.no_grad():
        arm, gripper, foresight = sources["seer"](sources["vision"], sources["text"],
                                                  torch.from_numpy(images).permute(0, 1, 2, 5, 3, 4),
                                                  torch.from_numpy(state), torch.from_numpy(tokens).long(), mask)
    errs = {"arm": max_rel_error(ours["arm"], arm),
            "gripper": max_rel_error(jax.nn.sigmoid(ours["gripper_logits"]), gripper),
            "foresight": max_rel_error(ours["foresight"], foresight)}
    print("converted Seer, end to end: " + ", ".join(f"{k} {v:.2e}" for k, v in errs.items()))
    assert max(errs.values()) <= 1e-5


def test_every_module_matches_its_pytorch_counterpart(sources, converted, inputs):
    p, ref, c = converted.params, sources["seer"], CFG
    images, _, tokens = inputs
    x_img = torch.from_numpy(images[:, 0, 0]).permute(0, 3, 1, 2)
    rng = np.random.default_rng(1)
    errs = {}
    with torch.no_grad():
        feats = sources["vision"](x_img)
        vit = MAEViT(c.patch_size, c.vit_width, c.vit_depth, c.vit_heads, c.vit_mlp_ratio)
        errs["vision_encoder"] = max_rel_error(
            vit.apply({"params": p["vision_encoder"]}, jnp.asarray(images[:, 0, 0])), feats)
        text = CLIPTextEncoder(c.text_vocab_size, c.text_context, c.text_width, c.text_layers, c.text_heads,
                               c.text_embed_dim)
        errs["text_encoder"] = max_rel_error(text.apply({"params": p["text_encoder"]}, jnp.asarray(tokens)),
                                             sources["text"](torch.from_numpy(tokens).long()))
        resampler = PerceiverResampler(c.num_resampler_query, c.resampler_depth, c.resampler_heads, c.resampler_dim_head)
        errs["perceiver_resampler"] = max_rel_error(
            resampler.apply({"params": p["perceiver_resampler"]}, jnp.asarray(feats[:, 1:].numpy())),
            ref.perceiver_resampler(feats[:, 1:]))
        for name in ("text_projector", "image_primary_projector", "image_wrist_projector",
                     "cls_token_primary_projector", "cls_token_wrist_projector"):
            x = torch.from_numpy(rng.standard_normal((3, getattr(ref, name).in_features)).astype(np.float32))
            errs[name] = max_rel_error(nn.Dense(c.hidden_dim).apply({"params": p[name]}, jnp.asarray(x.numpy())),
                                       getattr(ref, name)(x))
        mask = build_mask(c, seq_len=c.seq_len)
        h = torch.randn(2, mask.shape[0], c.hidden_dim)
        errs["backbone"] = max_rel_error(
            GPT2Backbone(c.num_layers, c.num_heads).apply({"params": p["backbone"]}, jnp.asarray(h.numpy()),
                                                           jnp.asarray(mask)),
            ref.transformer_backbone(h, additive(mask)))
    print("converted Seer, per module: " + ", ".join(f"{k} {v:.1e}" for k, v in errs.items()))
    assert max(errs.values()) <= 1e-5
    # Plain parameters land where the reference keeps them.
    np.testing.assert_array_equal(p["frs_tokens"], ref.obs_tokens.detach().numpy())
    np.testing.assert_array_equal(p["inv_tokens"], ref.action_pred_token.detach().numpy())
    np.testing.assert_array_equal(p["timestep_embedding"],
                                  ref.transformer_backbone_position_embedding.detach().numpy())
    np.testing.assert_array_equal(p["embedding_norm"]["scale"], ref.embedding_layer_norm.weight.detach().numpy())


def test_report_lists_dead_modules_and_notes(sources, converted):
    dead = {k.removeprefix("module.") for k in reference_checkpoint(sources["seer"])["model_state_dict"]
            if k.split(".")[1] in ("action_pose_encoder", "action_gripper_position_encoder", "action_projector",
                                   "recon_state_decoder", "recon_arm_state_decoder", "recon_gripper_state_decoder")}
    ignored = {k for reason, keys in converted.report.ignored.items() if "unused" in reason and ":" not in reason
               for k in keys}
    assert ignored == dead and len(dead) == 14
    notes = " | ".join(converted.report.notes)
    assert "reference epoch 4" in notes and "optimizer_state_dict" in notes and "vit_heads=4" in notes


def test_no_ddp_prefix_and_bare_state_dicts(sources, converted, tmp_path):
    d = sources["dir"]
    state = sources["seer"].state_dict()
    torch.save({"epoch": 1, "model_state_dict": state}, tmp_path / "plain.pth")
    torch.save(state, tmp_path / "bare.pth")
    for path in (tmp_path / "plain.pth", tmp_path / "bare.pth"):
        again = convert_seer(path, CFG, mae=d / "mae.pth", clip=d / "ViT-B-32.pt")
        jax.tree.map(np.testing.assert_array_equal, again.params, converted.params)


def test_encoders_inside_the_state_dict(sources, converted, tmp_path):
    """A full state dict (frozen encoders included, as `model.state_dict()` before pruning) needs no --mae/--clip."""
    from seer_jax.model.heads import foresight_positions

    state = {f"module.{k}": v for k, v in sources["seer"].state_dict().items()}
    state.update({f"module.vision_encoder.{k}": v for k, v in sources["vision"].state_dict().items()})
    state["module.vision_encoder.decoder_pred.weight"] = torch.zeros(3, 3)
    state.update({f"module.clip_model.{k}": v for k, v in sources["text"].state_dict().items()})
    state["module.attention_mask"] = additive(build_mask(CFG, seq_len=CFG.seq_len))
    table = np.asarray(foresight_positions(CFG.hidden_dim, CFG.num_obs_token_per_image, CFG.num_patches))
    state["module.image_decoder_position_embedding"] = torch.from_numpy(table)[None]
    torch.save({"epoch": 2, "model_state_dict": state}, tmp_path / "full.pth")
    full = convert_seer(tmp_path / "full.pth", CFG)
    jax.tree.map(np.testing.assert_array_equal, full.params, converted.params)
    state["module.image_decoder_position_embedding"] = torch.from_numpy(table + 0.5)[None]
    torch.save({"epoch": 2, "model_state_dict": state}, tmp_path / "learned.pth")
    with pytest.raises(ConversionError, match="'image_decoder_position_embedding' is not the foresight decoder's"):
        convert_seer(tmp_path / "learned.pth", CFG)


def _edited(sources, tmp_path, edit):
    ckpt = reference_checkpoint(sources["seer"])
    edit(ckpt["model_state_dict"])
    torch.save(ckpt, tmp_path / "edited.pth")
    return tmp_path / "edited.pth"


def test_missing_and_misshapen_keys(sources, tmp_path):
    d = sources["dir"]

    def edit(s):
        del s["module.transformer_backbone.h.1.mlp.c_fc.bias"]
        s["module.image_decoder_pred.weight"] = torch.zeros(10, CFG.hidden_dim)
        s["module.extra_head.weight"] = torch.zeros(2, 2)

    with pytest.raises(ConversionError) as e:
        convert_seer(_edited(sources, tmp_path, edit), CFG, mae=d / "mae.pth", clip=d / "ViT-B-32.pt")
    msg = str(e.value)
    assert "3 problem(s)" in msg
    assert "missing key 'transformer_backbone.h.1.mlp.c_fc.bias' (the model needs shape (128,))" in msg
    assert "'image_decoder_pred.weight': the checkpoint has shape (10, 32), the model needs (192, 32)" in msg
    assert "'extra_head.weight' (2, 2)" in msg


def test_config_mismatch_says_how_to_fix_it(sources):
    d = sources["dir"]
    with pytest.raises(ConversionError, match=r"seq_len: the checkpoint .* has 4, the config has 7[\s\S]*"
                                              r"--set model.seq_len=4"):
        convert_seer(d / "4.pth", replace(CFG, seq_len=7), mae=d / "mae.pth", clip=d / "ViT-B-32.pt")
    with pytest.raises(ConversionError, match=r"--mae .*mae.pth does not match the model config:\n  vit_width: "
                                              r"--mae .* has 64, the config has 32"):
        convert_seer(d / "4.pth", replace(CFG, vit_width=32, resampler_heads=2), mae=d / "mae.pth",
                     clip=d / "ViT-B-32.pt")


def test_missing_encoders_and_wrong_kinds(sources):
    d = sources["dir"]
    with pytest.raises(ConversionError) as e:
        convert_seer(d / "4.pth", CFG)
    assert "no vision_encoder weights" in str(e.value) and "pass --mae" in str(e.value)
    assert "no text_encoder weights" in str(e.value) and "pass --clip" in str(e.value)
    with pytest.raises(ConversionError, match="not a Seer reference checkpoint"):
        convert_seer(d / "mae.pth", CFG, mae=d / "mae.pth", clip=d / "ViT-B-32.pt")
    with pytest.raises(ConversionError, match="not an MAE checkpoint"):
        convert_seer(d / "4.pth", CFG, mae=d / "4.pth", clip=d / "ViT-B-32.pt")


def test_cli_with_converted_encoders(sources, converted, tmp_path, capsys):
    from seer_jax.checkpoint import describe_checkpoint, load_checkpoint
    from seer_jax.cli import main

    d = sources["dir"]
    assert main(["convert", "mae", str(d / "mae.pth"), str(tmp_path / "mae"), "--preset", "tiny", *SETS]) == 0
    assert main(["convert", "clip", str(d / "ViT-B-32.pt"), str(tmp_path / "clip"), "--preset", "tiny", *SETS]) == 0
    out = tmp_path / "seer"
    assert main(["convert", "seer", str(d / "4.pth"), str(out), "--preset", "tiny", *SETS,
                 "--mae", str(tmp_path / "mae"), "--clip", str(tmp_path / "clip")]) == 0
    printed = capsys.readouterr().out
    assert "unused action encoder of the reference" in printed and "seer-jax info --checkpoint" in printed
    loaded = load_checkpoint(out)
    assert loaded["config"].model == CFG and loaded["config"].name == "tiny"
    jax.tree.map(lambda a, b: np.testing.assert_array_equal(np.asarray(a), b), loaded["params"], converted.params)
    info = describe_checkpoint(out)
    assert not info["has_train_state"] and info["params_trainable"] > 0 and info["params_frozen"] > 0
    assert (out / "tokenizer" / "bpe_simple_vocab_16e6.txt.gz").is_file()
    with pytest.raises(SystemExit, match="seer-jax convert seer: unknown preset 'nope'"):
        main(["convert", "seer", str(d / "4.pth"), str(tmp_path / "x"), "--preset", "nope"])
    with pytest.raises(SystemExit, match="seer-jax convert seer: .*step 0 already exists"):
        main(["convert", "seer", str(d / "4.pth"), str(out), "--preset", "tiny", *SETS,
              "--mae", str(tmp_path / "mae"), "--clip", str(tmp_path / "clip")])
