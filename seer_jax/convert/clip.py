"""CLIP text tower -> the `text_encoder` subtree, plus the tokenizer's BPE merges.

Sources: OpenAI's TorchScript archive (`ViT-B-32.pt`, as `clip.load` downloads it; a pickled OpenAI state
dict works too; reference section 7.2) or a Hugging Face `CLIPModel` / `CLIPTextModelWithProjection`
directory. Only the text tower is converted; the visual tower and `logit_scale` are reported as ignored.

OpenAI keys -> ours: `token_embedding.weight` -> `token_embedding/embedding`, `positional_embedding`,
`transformer.resblocks.i.{ln_1, attn.in_proj_weight|bias (rows q;k;v), attn.out_proj, ln_2, mlp.c_fc,
mlp.c_proj}` -> `resblocks_i/{norm1, attn/qkv, attn/proj, norm2, mlp/fc1, mlp/fc2}`, `ln_final`,
`text_projection` (used as x @ P, so not transposed). OpenAI archives do not store the head count; as
OpenAI's own loader does, it is width // 64. Hugging Face: `text_model.embeddings.{token,position}_embedding`,
`text_model.encoder.layers.i.{layer_norm1, self_attn.q|k|v_proj (fused), self_attn.out_proj, layer_norm2,
mlp.fc1, mlp.fc2}`, `text_model.final_layer_norm`, `text_projection.weight` (a Linear, so transposed).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from seer_jax.config import ModelConfig
from seer_jax.convert.shapes import Converted, module_shapes
from seer_jax.convert.sources import is_hf_dir, load_state_dict_file, read_hf_dir
from seer_jax.convert.weights import ConversionError, Weights, check_tree
from seer_jax.model.tokenizer import Tokenizer, TokenizerError, find_vocab, read_bpe, vocab_file_in

FIELDS = ("text_vocab_size", "text_context", "text_width", "text_layers", "text_heads", "text_embed_dim")
VISUAL_REASON = "CLIP visual tower, unused by Seer"
SCALE_REASON = "CLIP's contrastive temperature, unused by Seer"
META_REASON = "TorchScript metadata (input_resolution, context_length, vocab_size)"


def _blocks(expected: dict) -> range:
    return range(sum(k.startswith("resblocks_") for k in expected))


def text_from_openai(w: Weights, expected: dict, prefix: str = "") -> dict:
    """OpenAI CLIP keys under `prefix` -> the `text_encoder` tree (shapes from `expected`)."""
    p = prefix
    width = expected["ln_final"]["scale"].shape[0]
    out = {"token_embedding": {"embedding": w.param(f"{p}token_embedding.weight", expected["token_embedding"]["embedding"])},
           "positional_embedding": w.param(f"{p}positional_embedding", expected["positional_embedding"]),
           "ln_final": w.layer_norm(f"{p}ln_final", expected["ln_final"]),
           "text_projection": w.param(f"{p}text_projection", expected["text_projection"])}
    for i in _blocks(expected):
        e, b = expected[f"resblocks_{i}"], f"{p}transformer.resblocks.{i}."
        out[f"resblocks_{i}"] = {
            "norm1": w.layer_norm(b + "ln_1", e["norm1"]), "norm2": w.layer_norm(b + "ln_2", e["norm2"]),
            "attn": {"qkv": {"kernel": w.take(b + "attn.in_proj_weight", (3 * width, width)).T,
                             "bias": w.take(b + "attn.in_proj_bias", (3 * width,))},
                     "proj": w.dense(b + "attn.out_proj", e["attn"]["proj"])},
            "mlp": {"fc1": w.dense(b + "mlp.c_fc", e["mlp"]["fc1"]), "fc2": w.dense(b + "mlp.c_proj", e["mlp"]["fc2"])},
        }
    w.ignore(f"{p}visual.*", VISUAL_REASON)
    w.ignore(f"{p}logit_scale", SCALE_REASON)
    for key in ("input_resolution", "context_length", "vocab_size"):
        w.ignore(p + key, META_REASON)
    return out


def text_from_hf(w: Weights, expected: dict) -> dict:
    """Hugging Face CLIP keys -> the `text_encoder` tree."""
    t = "text_model."
    out = {"token_embedding": {"embedding": w.param(f"{t}embeddings.token_embedding.weight",
                                                    expected["token_embedding"]["embedding"])},
           "positional_embedding": w.param(f"{t}embeddings.position_embedding.weight", expected["positional_embedding"]),
           "ln_final": w.layer_norm(f"{t}final_layer_norm", expected["ln_final"]),
           "text_projection": w.param("text_projection.weight", expected["text_projection"], lambda a: a.T,
                                      expected["text_projection"].shape[::-1])}
    for i in _blocks(expected):
        e, b = expected[f"resblocks_{i}"], f"{t}encoder.layers.{i}."
        out[f"resblocks_{i}"] = {
            "norm1": w.layer_norm(b + "layer_norm1", e["norm1"]), "norm2": w.layer_norm(b + "layer_norm2", e["norm2"]),
            "attn": {"qkv": w.fused_dense([b + f"self_attn.{n}_proj" for n in "qkv"], e["attn"]["qkv"]),
                     "proj": w.dense(b + "self_attn.out_proj", e["attn"]["proj"])},
            "mlp": {"fc1": w.dense(b + "mlp.fc1", e["mlp"]["fc1"]), "fc2": w.dense(b + "mlp.fc2", e["mlp"]["fc2"])},
        }
    w.ignore("vision_model.*", VISUAL_REASON)
    w.ignore("visual_projection.*", VISUAL_REASON)
    w.ignore("logit_scale", SCALE_REASON)
    w.ignore(f"{t}embeddings.position_ids", "position-id buffer (0..76)")
    return out


def openai_fields(w: Weights, prefix: str = "") -> dict:
    """The text tower's dimensions from an OpenAI state dict, as OpenAI's `build_model` reads them."""
    width = w.shape(f"{prefix}ln_final.weight")[0]
    return dict(text_vocab_size=w.shape(f"{prefix}token_embedding.weight")[0],
                text_context=w.shape(f"{prefix}positional_embedding")[0], text_width=width,
                text_layers=w.count_indexed(f"{prefix}transformer.resblocks."), text_heads=max(width // 64, 1),
                text_embed_dim=w.shape(f"{prefix}text_projection")[1])


def _hf_fields(config: dict, source: str) -> dict:
    kind = config.get("model_type")
    if kind == "clip":
        text = config.get("text_config") or {}
    elif kind == "clip_text_model":
        text = config
    else:
        raise ConversionError(f"{source}: config.json has model_type {kind!r}, expected 'clip' or 'clip_text_model'")
    if text.get("hidden_act", "quick_gelu") != "quick_gelu":
        raise ConversionError(f"{source}: the text tower uses hidden_act {text['hidden_act']!r}; seer-jax's CLIP text "
                              f"encoder is OpenAI's, with 'quick_gelu'")
    width = text.get("hidden_size", 512)
    if text.get("intermediate_size", 2048) != 4 * width:
        raise ConversionError(f"{source}: intermediate_size {text.get('intermediate_size')} is not 4 x hidden_size "
                              f"{width}, which the CLIP text encoder assumes")
    return dict(text_vocab_size=text.get("vocab_size", 49408), text_context=text.get("max_position_embeddings", 77),
                text_width=width, text_layers=text.get("num_hidden_layers", 12),
                text_heads=text.get("num_attention_heads", 8),
                text_embed_dim=config.get("projection_dim", text.get("projection_dim", 512)))


def load_clip_tokenizer(src: Path | None, vocab: str | Path | None, vocab_size: int) -> tuple[list, str]:
    """(merges, where they came from): `vocab`, else the tokenizer files in the directory `src`, else `find_vocab()`."""
    try:
        if vocab is not None:
            path = find_vocab(vocab)
        elif src is not None and src.is_dir() and vocab_file_in(src) is not None:
            path = vocab_file_in(src)
        else:
            path = find_vocab(None)
        merges, table = read_bpe(path)
        tokenizer = Tokenizer(merges, table, source=str(path))
    except TokenizerError as e:
        raise ConversionError(f"the CLIP tokenizer: {e}") from None
    if tokenizer.vocab_size != vocab_size:
        raise ConversionError(f"the tokenizer from {path} has {tokenizer.vocab_size} ids, but the text tower's token "
                              f"embedding has {vocab_size} rows")
    return merges, str(path)


def convert_clip(src: str | Path, base: ModelConfig, vocab: str | Path | None = None,
                 trust_pickle: bool = False) -> Converted:
    """OpenAI's CLIP archive or a Hugging Face CLIP directory -> `text_encoder` params, fields and tokenizer."""
    src = Path(src)
    if is_hf_dir(src):
        config, state = read_hf_dir(src, trust_pickle)
        fields = _hf_fields(config, str(src))
        w = Weights(state, str(src), "Hugging Face CLIP")
        eps = (config.get("text_config") or config).get("layer_norm_eps", 1e-5)
        if eps != 1e-5:
            w.report.notes.append(f"layer_norm_eps={eps:g} in the config; seer-jax's CLIP text encoder uses 1e-5")
        convert = lambda e: text_from_hf(w, e)
    elif src.is_file():
        state = load_state_dict_file(src, trust_pickle)
        if not (isinstance(state, dict) and "token_embedding.weight" in state and "ln_final.weight" in state):
            keys = list(state)[:10] if isinstance(state, dict) else type(state).__name__
            raise ConversionError(f"{src}: not an OpenAI CLIP model: expected a TorchScript archive or state dict with "
                                  f"'token_embedding.weight' and 'ln_final.weight'; found {keys}")
        w = Weights(state, str(src), "OpenAI CLIP")
        fields = openai_fields(w)
        convert = lambda e: text_from_openai(w, e)
    else:
        raise ConversionError(f"{src}: neither an OpenAI CLIP archive nor a Hugging Face CLIP directory"
                              + ("" if src.exists() else " (it does not exist)"))
    expected = module_shapes(replace(base, **fields), "text_encoder")
    params = convert(expected)
    report = w.finish()
    check_tree(params, expected, "text_encoder")
    merges, vocab_source = load_clip_tokenizer(src, vocab, fields["text_vocab_size"])
    report.notes.append(f"tokenizer: {vocab_source}")
    return Converted(params, fields, report, extras={"merges": merges, "vocab_source": vocab_source})
