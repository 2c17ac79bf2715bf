"""`convert mae`: facebookresearch MAE .pth and Hugging Face ViTMAE dirs -> vision_encoder, parity and errors."""

import argparse
import json
from dataclasses import replace

import jax.numpy as jnp
import numpy as np
import pytest
import torch

from convert.torch_reference import MAEEncoder, max_rel_error, perturb, sincos_table, small_config
from seer_jax.convert.mae import convert_mae
from seer_jax.convert.weights import ConversionError
from seer_jax.model.vit import MAEViT

transformers = pytest.importorskip("transformers")

CFG = small_config()


def vit_apply(params, images, fields):
    vit = MAEViT(fields["patch_size"], fields["vit_width"], fields["vit_depth"], fields["vit_heads"],
                 fields["vit_mlp_ratio"], dtype=jnp.float32)
    return vit.apply({"params": params}, jnp.asarray(images.permute(0, 2, 3, 1).numpy()))


@pytest.fixture(scope="module")
def encoder():
    torch.manual_seed(0)
    return perturb(MAEEncoder(CFG.image_size, CFG.patch_size, CFG.vit_width, CFG.vit_depth, CFG.vit_heads).eval())


@pytest.fixture()
def write_pth(tmp_path, encoder):
    def write(edit=None, name="mae.pth", **extra):
        state = {k: v.clone() for k, v in encoder.state_dict().items()}
        if edit:
            edit(state)
        path = tmp_path / name
        torch.save({"model": state, **extra}, path)
        return path
    return write


def hf_mae(cls, heads=2, **kw):
    torch.manual_seed(1)
    config = transformers.ViTMAEConfig(hidden_size=CFG.vit_width, num_hidden_layers=CFG.vit_depth,
                                       num_attention_heads=heads, intermediate_size=4 * CFG.vit_width,
                                       image_size=CFG.image_size, patch_size=CFG.patch_size, mask_ratio=0.0,
                                       decoder_hidden_size=32, decoder_num_hidden_layers=1,
                                       decoder_num_attention_heads=2, decoder_intermediate_size=64, **kw)
    model = perturb(cls(config).eval())
    embeddings = model.vit.embeddings if hasattr(model, "vit") else model.embeddings
    table = np.concatenate([np.zeros((1, CFG.vit_width), np.float32), sincos_table(CFG.vit_width, 4)])
    with torch.no_grad():  # transformers 5.27 leaves MAE's fixed table at zeros when built from a config
        embeddings.position_embeddings.copy_(torch.from_numpy(table)[None])
    return model


def hf_reference(model, images):
    encoder = model.vit if hasattr(model, "vit") else model
    noise = torch.arange((CFG.image_size // CFG.patch_size) ** 2, dtype=torch.float32).expand(images.shape[0], -1)
    with torch.no_grad():
        return encoder(images, noise=noise).last_hidden_state  # identity patch order


def test_mae_pth_parity_and_report(write_pth, encoder):
    conv = convert_mae(write_pth(), CFG)
    assert conv.fields == dict(vit_width=64, vit_depth=2, vit_heads=4, vit_mlp_ratio=4, patch_size=8, image_size=32)
    images = torch.randn(3, 3, 32, 32)
    with torch.no_grad():
        want = encoder(images)
    err = max_rel_error(vit_apply(conv.params, images, conv.fields), want)
    print(f"MAE .pth -> vision_encoder: max rel error {err:.2e}")
    assert err <= 1e-5
    ignored = {k for keys in conv.report.ignored.values() for k in keys}
    assert ignored == {"pos_embed"} and conv.report.converted == len(encoder.state_dict()) - 1
    assert any("head count" in n for n in conv.report.notes)


@pytest.mark.parametrize("cls", ["ViTMAEModel", "ViTMAEForPreTraining"])
def test_hf_dir_parity(tmp_path, cls):
    model = hf_mae(getattr(transformers, cls), layer_norm_eps=1e-6)  # the original MAE's eps
    model.save_pretrained(tmp_path / "hf")
    conv = convert_mae(tmp_path / "hf", CFG)
    assert conv.fields["vit_heads"] == 2  # from the HF config, not the preset's 4
    images = torch.randn(2, 3, 32, 32)
    err = max_rel_error(vit_apply(conv.params, images, conv.fields), hf_reference(model, images))
    print(f"HF {cls} dir -> vision_encoder: max rel error {err:.2e}")
    assert err <= 1e-5
    decoder = [k for reason, keys in conv.report.ignored.items() if "decoder" in reason for k in keys]
    assert bool(decoder) == (cls == "ViTMAEForPreTraining")
    assert not conv.report.notes


def test_hf_default_eps_is_noted(tmp_path):
    hf_mae(transformers.ViTMAEModel).save_pretrained(tmp_path / "hf")  # HF's default layer_norm_eps, 1e-12
    conv = convert_mae(tmp_path / "hf", CFG)
    assert any("layer_norm_eps=1e-12" in n and "1e-6" in n for n in conv.report.notes)


def test_cli_writes_a_checkpoint(write_pth, tmp_path, capsys):
    from seer_jax.checkpoint import describe_checkpoint, load_checkpoint
    from seer_jax.cli import main

    out = tmp_path / "out"
    assert main(["convert", "mae", str(write_pth()), str(out), "--preset", "tiny", "--set", "model.vit_heads=4"]) == 0
    assert "inspect it with: seer-jax info --checkpoint" in capsys.readouterr().out
    loaded = load_checkpoint(out)
    assert loaded["step"] == 0 and list(loaded["params"]) == ["vision_encoder"]
    assert (loaded["config"].model.vit_width, loaded["config"].model.image_size) == (64, 32)
    direct = convert_mae(write_pth(), replace(CFG, vit_heads=4))
    np.testing.assert_array_equal(np.asarray(loaded["params"]["vision_encoder"]["blocks_1"]["attn"]["qkv"]["kernel"]),
                                  direct.params["blocks_1"]["attn"]["qkv"]["kernel"])
    info = describe_checkpoint(out)
    assert info["params_frozen"] > 0 and info["params_trainable"] == 0
    report = json.loads((out / "conversion_report.json").read_text())
    assert report["format"] == "MAE .pth (timm keys)" and report["converted_keys"] == direct.report.converted


def _del(key):
    return lambda s: s.pop(key)


@pytest.mark.parametrize("edit, message", [
    (_del("blocks.1.attn.proj.bias"), r"missing key 'blocks.1.attn.proj.bias' \(the model needs shape \(64,\)\)"),
    (lambda s: s.__setitem__("norm.weight", torch.ones(63)),
     r"'norm.weight': the checkpoint has shape \(63,\), the model needs \(64,\)"),
    (lambda s: s.__setitem__("head.weight", torch.ones(10, 64)),
     r"1 unexpected keys that no rule converts or ignores: 'head.weight' \(10, 64\)"),
    (lambda s: s["pos_embed"].add_(0.1), r"'pos_embed' is not the MAE's fixed 2-D sin-cos position table"),
])
def test_bad_state_dicts(write_pth, edit, message):
    with pytest.raises(ConversionError, match=message):
        convert_mae(write_pth(edit), CFG)


def test_bad_files(write_pth, tmp_path):
    good = write_pth().read_bytes()
    (tmp_path / "cut.pth").write_bytes(good[: len(good) // 2])
    with pytest.raises(ConversionError, match=r"cut.pth .* zip archive without its central directory: the file is trunc"):
        convert_mae(tmp_path / "cut.pth", CFG)
    (tmp_path / "notes.txt").write_text("not a checkpoint")
    with pytest.raises(ConversionError, match=r"notes.txt \(16 bytes\) as a PyTorch file"):
        convert_mae(tmp_path / "notes.txt", CFG)
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pth")
    with pytest.raises(ConversionError, match=r"not an MAE checkpoint: expected a dict with 'model'.*\['weights'\]"):
        convert_mae(tmp_path / "other.pth", CFG)
    with pytest.raises(ConversionError, match="does not exist"):
        convert_mae(tmp_path / "missing.pth", CFG)
    untrusted = write_pth(name="train.pth", args=argparse.Namespace(lr=1.0))
    with pytest.raises(ConversionError, match=r"e.g. argparse.Namespace.*pass --trust-pickle"):
        convert_mae(untrusted, CFG)
    assert convert_mae(untrusted, CFG, trust_pickle=True).report.notes[0] == "top-level entries not converted: ['args']"


def test_bad_hf_dirs(tmp_path):
    hf_mae(transformers.ViTMAEModel, hidden_act="relu").save_pretrained(tmp_path / "relu")
    with pytest.raises(ConversionError, match="hidden_act 'relu'"):
        convert_mae(tmp_path / "relu", CFG)
    (tmp_path / "relu" / "model.safetensors").unlink()
    with pytest.raises(ConversionError, match="holds no weights"):
        convert_mae(tmp_path / "relu", CFG)
    hf_mae(transformers.ViTMAEModel).save_pretrained(tmp_path / "cut")
    data = (tmp_path / "cut" / "model.safetensors").read_bytes()
    (tmp_path / "cut" / "model.safetensors").write_bytes(data[: len(data) // 2])
    with pytest.raises(ConversionError, match="as safetensors: .*Is it truncated"):
        convert_mae(tmp_path / "cut", CFG)
