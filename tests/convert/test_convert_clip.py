"""`convert clip`: OpenAI's TorchScript archive and Hugging Face CLIP dirs -> text_encoder + tokenizer."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from convert.torch_reference import OpenAICLIPText, max_rel_error, perturb, small_config
from seer_jax.convert.clip import convert_clip
from seer_jax.convert.weights import ConversionError
from seer_jax.model.clip_text import CLIPTextEncoder
from seer_jax.model.tokenizer import find_vocab, load_tokenizer, read_bpe

transformers = pytest.importorskip("transformers")

CFG = small_config()
TEXTS = ["pick up the red block", "open the drawer and put the blue cube inside", "x", "turn on the light " * 30]


def text_apply(conv, ids):
    f = conv.fields
    enc = CLIPTextEncoder(f["text_vocab_size"], f["text_context"], f["text_width"], f["text_layers"], f["text_heads"],
                          f["text_embed_dim"])
    return enc.apply({"params": conv.params}, jnp.asarray(ids, jnp.int32))


@pytest.fixture(scope="module")
def openai_text():
    torch.manual_seed(0)
    return perturb(OpenAICLIPText(width=CFG.text_width, layers=CFG.text_layers, embed=CFG.text_embed_dim).eval())


@pytest.fixture(scope="module")
def ids():
    return load_tokenizer()(TEXTS)


@pytest.mark.parametrize("fmt", ["torchscript", "torchscript_fp16", "state_dict"])
def test_openai_archive_parity(tmp_path, openai_text, ids, fmt):
    path = tmp_path / "ViT-B-32.pt"
    model = OpenAICLIPText(width=CFG.text_width, layers=CFG.text_layers, embed=CFG.text_embed_dim).eval()
    model.load_state_dict(openai_text.state_dict())
    if fmt == "torchscript_fp16":  # OpenAI's archive stores fp16 weights; clip.load(jit=False) makes them fp32 on CPU
        model = model.half()
    if fmt == "state_dict":
        torch.save(model.state_dict(), path)
    else:
        torch.jit.script(model).save(str(path))
    conv = convert_clip(path, CFG)
    assert conv.fields == dict(text_vocab_size=49408, text_context=77, text_width=128, text_layers=2, text_heads=2,
                               text_embed_dim=64)
    assert all(np.asarray(x).dtype == np.float32 for x in jax.tree.leaves(conv.params))
    with torch.no_grad():
        want = model.float()(torch.from_numpy(ids).long())
    err = max_rel_error(text_apply(conv, ids), want)
    print(f"OpenAI CLIP ({fmt}) -> text_encoder: max rel error {err:.2e}")
    assert err <= 1e-5
    reasons = conv.report.ignored
    assert set(reasons["CLIP visual tower, unused by Seer"]) == {k for k in model.state_dict() if k.startswith("visual.")}
    assert reasons["CLIP's contrastive temperature, unused by Seer"] == ["logit_scale"]
    assert conv.extras["vocab_source"] == str(find_vocab())


@pytest.fixture(scope="module")
def hf_clip_dir(tmp_path_factory):
    torch.manual_seed(1)
    config = transformers.CLIPConfig(
        text_config=dict(hidden_size=CFG.text_width, intermediate_size=4 * CFG.text_width, num_hidden_layers=2,
                         num_attention_heads=4),
        vision_config=dict(hidden_size=32, intermediate_size=64, num_hidden_layers=1, num_attention_heads=2,
                           image_size=32, patch_size=16), projection_dim=CFG.text_embed_dim)
    model = perturb(transformers.CLIPModel(config).eval())
    path = tmp_path_factory.mktemp("hf") / "clip"
    model.save_pretrained(path)
    ours = load_tokenizer()
    merges, _ = read_bpe(find_vocab())
    transformers.CLIPTokenizer(vocab=dict(ours.encoder), merges=merges[:48894]).save_pretrained(path)
    return model, path


def test_hf_clip_dir_parity(hf_clip_dir, ids):
    model, path = hf_clip_dir
    conv = convert_clip(path, CFG)
    assert conv.fields["text_heads"] == 4  # from the HF config
    with torch.no_grad():
        pooled = model.text_model(input_ids=torch.from_numpy(ids).long()).pooler_output
        want = model.text_projection(pooled)
    err = max_rel_error(text_apply(conv, ids), want)
    print(f"HF CLIPModel dir -> text_encoder: max rel error {err:.2e}")
    assert err <= 1e-5
    ignored = {k for keys in conv.report.ignored.values() for k in keys}
    assert "logit_scale" in ignored and "visual_projection.weight" in ignored
    assert all(k in ignored for k in model.state_dict() if k.startswith("vision_model."))
    assert conv.extras["vocab_source"] == str(path / "tokenizer.json")  # the directory's own tokenizer


def test_cli_saves_tokenizer_beside_the_checkpoint(hf_clip_dir, tmp_path):
    from seer_jax.checkpoint import load_checkpoint
    from seer_jax.cli import main

    out = tmp_path / "out"
    assert main(["convert", "clip", str(hf_clip_dir[1]), str(out), "--preset", "tiny"]) == 0
    assert (out / "tokenizer" / "bpe_simple_vocab_16e6.txt.gz").is_file()
    np.testing.assert_array_equal(load_tokenizer(out)(TEXTS), load_tokenizer()(TEXTS))
    loaded = load_checkpoint(out)
    assert list(loaded["params"]) == ["text_encoder"] and loaded["config"].model.text_heads == 4
    assert json.loads((out / "conversion_report.json").read_text())["format"] == "Hugging Face CLIP"


def test_bad_inputs(tmp_path, openai_text, hf_clip_dir):
    state = dict(openai_text.state_dict())
    del state["text_projection"]
    torch.save(state, tmp_path / "no_proj.pt")
    with pytest.raises(ConversionError, match="missing key 'text_projection'"):
        convert_clip(tmp_path / "no_proj.pt", CFG)
    state = dict(openai_text.state_dict())
    state["transformer.resblocks.1.attn.in_proj_weight"] = torch.zeros(10, 128)
    torch.save(state, tmp_path / "bad_shape.pt")
    with pytest.raises(ConversionError, match=r"'transformer.resblocks.1.attn.in_proj_weight': the checkpoint has "
                                              r"shape \(10, 128\), the model needs \(384, 128\)"):
        convert_clip(tmp_path / "bad_shape.pt", CFG)
    torch.jit.script(openai_text).save(str(tmp_path / "full.pt"))
    data = (tmp_path / "full.pt").read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 3])
    with pytest.raises(ConversionError, match="the file is truncated"):
        convert_clip(tmp_path / "cut.pt", CFG)
    torch.save({"model": {"x": torch.zeros(1)}}, tmp_path / "mae_like.pt")
    with pytest.raises(ConversionError, match="not an OpenAI CLIP model"):
        convert_clip(tmp_path / "mae_like.pt", CFG)
    cfg_path = hf_clip_dir[1] / "config.json"
    config = json.loads(cfg_path.read_text())
    config["text_config"]["hidden_act"] = "gelu"
    bad_dir = tmp_path / "gelu"
    bad_dir.mkdir()
    (bad_dir / "config.json").write_text(json.dumps(config))
    (bad_dir / "model.safetensors").symlink_to(hf_clip_dir[1] / "model.safetensors")
    with pytest.raises(ConversionError, match="hidden_act 'gelu'"):
        convert_clip(bad_dir, CFG)


def test_tokenizer_must_fit_the_text_tower(tmp_path):
    model = OpenAICLIPText(vocab=1000, width=64, layers=1, embed=32).eval()
    torch.save(model.state_dict(), tmp_path / "small_vocab.pt")
    with pytest.raises(ConversionError, match="has 49408 ids, but the text tower's token embedding has 1000 rows"):
        convert_clip(tmp_path / "small_vocab.pt", CFG)
