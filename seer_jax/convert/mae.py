"""MAE ViT encoder -> the `vision_encoder` subtree.

Sources: the facebookresearch MAE `.pth` (a dict whose `model` holds timm-style keys, reference section 7.1;
a bare state dict works too) or a Hugging Face ViTMAE directory (`ViTMAEModel` or `ViTMAEForPreTraining`,
config + safetensors/bin). The fixed sin-cos position table is not copied but checked against the one
seer-jax regenerates; the MAE decoder is reported as ignored.

timm keys -> ours, per block i: `blocks.i.norm1|norm2` -> `blocks_i/norm1|norm2`, `blocks.i.attn.qkv|proj` ->
`blocks_i/attn/qkv|proj`, `blocks.i.mlp.fc1|fc2` -> `blocks_i/mlp/fc1|fc2`; `patch_embed.proj` -> `patch_embed`,
`cls_token`, `norm`. Hugging Face: `layernorm_before|after` -> norm1|norm2, query|key|value (fused in that
order) -> qkv, `attention.output.dense` -> proj, `intermediate.dense` -> fc1, `output.dense` -> fc2,
`embeddings.patch_embeddings.projection` -> patch_embed, `layernorm` -> norm.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from seer_jax.config import ModelConfig
from seer_jax.convert.shapes import Converted, module_shapes
from seer_jax.convert.sources import is_hf_dir, load_state_dict_file, read_hf_dir, strip_prefix
from seer_jax.convert.weights import ConversionError, Weights, check_tree
from seer_jax.model.layers import sincos_2d

FIELDS = ("vit_width", "vit_depth", "vit_heads", "vit_mlp_ratio", "patch_size", "image_size")
DECODER_REASON = "MAE decoder, unused by Seer"
POS_REASON = "MAE's fixed 2-D sin-cos position table"

# Hugging Face block layouts: key names as `save_pretrained` writes them (transformers 4 and 5), and the
# in-memory names of transformers 5 (a `torch.save(model.state_dict())`).
_HF_LAYOUTS = {
    "encoder.layer.": dict(norm1="layernorm_before", norm2="layernorm_after",
                           qkv=("attention.attention.query", "attention.attention.key", "attention.attention.value"),
                           proj="attention.output.dense", fc1="intermediate.dense", fc2="output.dense"),
    "layers.": dict(norm1="layernorm_before", norm2="layernorm_after",
                    qkv=("attention.q_proj", "attention.k_proj", "attention.v_proj"),
                    proj="attention.o_proj", fc1="mlp.fc1", fc2="mlp.fc2"),
}


def check_position_table(w: Weights, key: str, width: int) -> None:
    """`key` (1, 1 + g^2, width) must be MAE's table: a zero [CLS] row, then the sin-cos of the g x g grid."""
    shape = w.shape(key)
    grid = math.isqrt(max(shape[1] - 1, 0)) if len(shape) == 3 else 0
    if len(shape) != 3 or shape[0] != 1 or shape[2] != width or grid * grid != shape[1] - 1:
        w.ignore(key, POS_REASON)
        w.problem(f"{key!r}: shape {shape} is not (1, 1 + g*g, {width}) for a g x g patch grid")
        return
    want = np.concatenate([np.zeros((1, width), np.float32), sincos_2d(width, grid)])[None]
    w.fixed(key, want, POS_REASON)


def vit_from_timm(w: Weights, expected: dict, prefix: str = "") -> dict:
    """timm / facebookresearch MAE keys under `prefix` -> the `vision_encoder` tree (shapes from `expected`)."""
    p = prefix
    out = {"patch_embed": w.conv(f"{p}patch_embed.proj", expected["patch_embed"]),
           "cls_token": w.param(f"{p}cls_token", expected["cls_token"]),
           "norm": w.layer_norm(f"{p}norm", expected["norm"])}
    for i in range(sum(k.startswith("blocks_") for k in expected)):
        out[f"blocks_{i}"] = w.timm_block(f"{p}blocks.{i}.", expected[f"blocks_{i}"])
    if f"{p}pos_embed" in w:
        check_position_table(w, f"{p}pos_embed", expected["cls_token"].shape[-1])
    for pattern in ("decoder_*", "mask_token"):
        w.ignore(p + pattern, DECODER_REASON)
    return out


def vit_from_hf(w: Weights, expected: dict, prefix: str = "") -> dict:
    """Hugging Face ViTMAE keys under `prefix` -> the `vision_encoder` tree."""
    layer_prefix = next((lp for lp in _HF_LAYOUTS if w.has_prefix(f"{prefix}{lp}0.")), None)
    if layer_prefix is None:
        raise ConversionError(f"{w.source}: no ViTMAE layers found (no key starts with {prefix}encoder.layer.0. "
                              f"or {prefix}layers.0.)")
    names, p = _HF_LAYOUTS[layer_prefix], prefix
    out = {"patch_embed": w.conv(f"{p}embeddings.patch_embeddings.projection", expected["patch_embed"]),
           "cls_token": w.param(f"{p}embeddings.cls_token", expected["cls_token"]),
           "norm": w.layer_norm(f"{p}layernorm", expected["norm"])}
    for i in range(sum(k.startswith("blocks_") for k in expected)):
        e, b = expected[f"blocks_{i}"], f"{p}{layer_prefix}{i}."
        out[f"blocks_{i}"] = {
            "norm1": w.layer_norm(b + names["norm1"], e["norm1"]), "norm2": w.layer_norm(b + names["norm2"], e["norm2"]),
            "attn": {"qkv": w.fused_dense([b + n for n in names["qkv"]], e["attn"]["qkv"]),
                     "proj": w.dense(b + names["proj"], e["attn"]["proj"])},
            "mlp": {"fc1": w.dense(b + names["fc1"], e["mlp"]["fc1"]), "fc2": w.dense(b + names["fc2"], e["mlp"]["fc2"])},
        }
    if f"{p}embeddings.position_embeddings" in w:
        check_position_table(w, f"{p}embeddings.position_embeddings", expected["cls_token"].shape[-1])
    w.ignore("decoder.*", DECODER_REASON)
    return out


def _timm_fields(w: Weights, base: ModelConfig) -> dict:
    width, _, patch, _ = w.shape("patch_embed.proj.weight")
    if width % base.vit_heads:
        raise ConversionError(f"{w.source}: width {width} is not divisible by vit_heads={base.vit_heads}; timm-style "
                              f"checkpoints do not store the head count, give it with --set model.vit_heads=N")
    fields = dict(vit_width=width, vit_depth=w.count_indexed("blocks."), vit_heads=base.vit_heads,
                  vit_mlp_ratio=w.shape("blocks.0.mlp.fc1.weight")[0] // width, patch_size=patch,
                  image_size=base.image_size)
    if "pos_embed" in w:
        fields["image_size"] = math.isqrt(w.shape("pos_embed")[1] - 1) * patch
    w.report.notes.append(f"timm-style checkpoints do not store the head count: vit_heads={base.vit_heads} "
                          f"(from the preset)")
    return fields


def _hf_fields(config: dict, source: str) -> dict:
    if config.get("model_type") != "vit_mae":
        raise ConversionError(f"{source}: config.json has model_type {config.get('model_type')!r}, expected 'vit_mae'")
    problems = []
    if config.get("hidden_act", "gelu") != "gelu":
        problems.append(f"hidden_act {config['hidden_act']!r} (the MAE encoder uses exact 'gelu')")
    if not config.get("qkv_bias", True):
        problems.append("qkv_bias false (the MAE encoder has q/k/v biases)")
    if config.get("num_channels", 3) != 3:
        problems.append(f"num_channels {config['num_channels']} (RGB input needs 3)")
    width, inter = config.get("hidden_size", 768), config.get("intermediate_size", 3072)
    if inter % width:
        problems.append(f"intermediate_size {inter} is not a multiple of hidden_size {width}")
    if problems:
        raise ConversionError(f"{source}: this ViTMAE cannot be represented: " + "; ".join(problems))
    return dict(vit_width=width, vit_depth=config.get("num_hidden_layers", 12),
                vit_heads=config.get("num_attention_heads", 12), vit_mlp_ratio=inter // width,
                patch_size=config.get("patch_size", 16), image_size=config.get("image_size", 224))


def convert_mae(src: str | Path, base: ModelConfig, trust_pickle: bool = False) -> Converted:
    """An MAE `.pth` or Hugging Face ViTMAE directory -> `vision_encoder` params and the ViT config fields.

    `base` supplies what the source does not say (the head count of timm-style files) and the rest of the
    model config the fields are checked in.
    """
    src = Path(src)
    if is_hf_dir(src):
        config, state = read_hf_dir(src, trust_pickle)
        fields = _hf_fields(config, str(src))
        state = strip_prefix(state, "vit.") if any(k.startswith("vit.") for k in state) else state
        w = Weights(state, str(src), "Hugging Face ViTMAE")
        eps = config.get("layer_norm_eps", 1e-12)
        if eps != 1e-6:
            w.report.notes.append(f"the Hugging Face config says layer_norm_eps={eps:g}; seer-jax's MAE uses 1e-6, the "
                                  f"original MAE's value (outputs differ by about eps / activation variance: "
                                  f"negligible for trained MAE weights)")
        fn = vit_from_hf
    elif src.is_file():
        data = load_state_dict_file(src, trust_pickle)
        if isinstance(data, dict) and isinstance(data.get("model"), dict):
            state, extra = data["model"], [k for k in data if k != "model"]
        elif isinstance(data, dict) and "patch_embed.proj.weight" in data:
            state, extra = data, []
        else:
            keys = list(data)[:10] if isinstance(data, dict) else type(data).__name__
            raise ConversionError(f"{src}: not an MAE checkpoint: expected a dict with 'model' (facebookresearch MAE) "
                                  f"or a timm state dict with 'patch_embed.proj.weight'; found {keys}")
        w = Weights(state, str(src), "MAE .pth (timm keys)")
        if extra:
            w.report.notes.append(f"top-level entries not converted: {extra}")
        fields = _timm_fields(w, base)
        fn = vit_from_timm
    else:
        raise ConversionError(f"{src}: neither an MAE .pth file nor a Hugging Face ViTMAE directory"
                              + ("" if src.exists() else " (it does not exist)"))
    cfg = replace(base, **fields)
    expected = module_shapes(cfg, "vision_encoder")
    params = fn(w, expected)
    report = w.finish()
    check_tree(params, expected, "vision_encoder")
    return Converted(params, fields, report)
