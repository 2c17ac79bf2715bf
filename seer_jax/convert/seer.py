"""The reference's Seer training checkpoint (+ MAE + CLIP) -> a complete seer-jax parameter tree.

The source is `<epoch>.pth`: `{epoch, model_state_dict, optimizer_state_dict, lr_scheduler_state_dict}`
(a bare state dict works too), keys with or without DDP's `module.` prefix, holding only the trainable
modules (reference section 7.3). The frozen encoders come from `--mae` and `--clip` (sources or converted
seer-jax checkpoints), or from the state dict's own `vision_encoder.*` / `clip_model.*` keys if it has them.
The optimizer and scheduler states are not converted: a converted checkpoint starts a run, it does not
resume one.

Reference key -> ours:
  text_projector, image_{primary,wrist}_projector, cls_token_{primary,wrist}_projector  -> same names
  arm_state_encoder / gripper_state_encoder / state_projector    -> state_encoder/{arm, gripper, projector}
  perceiver_resampler.latents, .norm                               -> perceiver_resampler/{latents, norm}
  perceiver_resampler.layers.i.0.{norm_media,norm_latents,to_q,to_kv,to_out} -> perceiver_resampler/attn_i/...
  perceiver_resampler.layers.i.1.{0, 1, 3}                         -> ff_norm_i, ff_i/fc1, ff_i/fc2
  obs_tokens / action_pred_token                                   -> frs_tokens / inv_tokens
  transformer_backbone_position_embedding / embedding_layer_norm  -> timestep_embedding / embedding_norm
  transformer_backbone.h.i.{ln_1, attn.c_attn, attn.c_proj, ln_2, mlp.c_fc, mlp.c_proj} (Conv1D: no transpose)
      -> backbone/h_i/{norm1, attn/qkv, attn/proj, norm2, mlp/fc1, mlp/fc2}
  transformer_backbone.ln_f                                        -> backbone/ln_f
  action_decoder.0 / .2, arm_action_decoder.0, gripper_action_decoder.0 -> action_decoder/{fc1, fc2, arm, gripper}
  mask_token, image_decoder_obs_pred_projector, image_decoder.j.*, image_decoder_norm, image_decoder_pred
      -> foresight_decoder/{mask_token, obs_pred_projector, blocks_j, norm, pred}
Ignored, with the reason in the report: the dead action encoder and state-reconstruction decoder
(reference sections 2.5, 2.7), the attention mask (rebuilt from the config) and the decoder's fixed
position table (checked, then regenerated).
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from seer_jax.config import ModelConfig
from seer_jax.convert import clip as clip_convert
from seer_jax.convert import mae as mae_convert
from seer_jax.convert.shapes import Converted, check_fields, model_shapes
from seer_jax.convert.sources import is_hf_dir, load_state_dict_file, strip_prefix
from seer_jax.convert.weights import ConversionError, Report, Weights, check_finite, check_tree

DEAD = {
    "action_pose_encoder.*": "unused action encoder of the reference (never called in its forward)",
    "action_gripper_position_encoder.*": "unused action encoder of the reference (never called in its forward)",
    "action_projector.*": "unused action encoder of the reference (never called in its forward)",
    "recon_state_decoder.*": "unused state-reconstruction decoder of the reference",
    "recon_arm_state_decoder.*": "unused state-reconstruction decoder of the reference",
    "recon_gripper_state_decoder.*": "unused state-reconstruction decoder of the reference",
    "attention_mask": "attention mask, rebuilt from the config's flags",
    "transformer_backbone.h.*.attn.bias": "GPT-2 causal-mask buffer, never applied by the reference",
    "transformer_backbone.h.*.attn.masked_bias": "GPT-2 causal-mask buffer, never applied by the reference",
}
PROJECTORS = ("text_projector", "image_primary_projector", "image_wrist_projector", "cls_token_primary_projector",
              "cls_token_wrist_projector")


def resampler_from_reference(w: Weights, e: dict, prefix: str = "perceiver_resampler.") -> dict:
    out = {"latents": w.param(prefix + "latents", e["latents"]), "norm": w.layer_norm(prefix + "norm", e["norm"])}
    for i in range(sum(k.startswith("attn_") for k in e)):
        a, f, ea = f"{prefix}layers.{i}.0.", f"{prefix}layers.{i}.1.", e[f"attn_{i}"]
        out[f"attn_{i}"] = {"norm_media": w.layer_norm(a + "norm_media", ea["norm_media"]),
                            "norm_latents": w.layer_norm(a + "norm_latents", ea["norm_latents"]),
                            **{n: w.dense(a + n, ea[n]) for n in ("to_q", "to_kv", "to_out")}}
        out[f"ff_norm_{i}"] = w.layer_norm(f + "0", e[f"ff_norm_{i}"])
        out[f"ff_{i}"] = {"fc1": w.dense(f + "1", e[f"ff_{i}"]["fc1"]), "fc2": w.dense(f + "3", e[f"ff_{i}"]["fc2"])}
    return out


def gpt2_from_hf(w: Weights, e: dict, prefix: str = "transformer_backbone.") -> dict:
    """HF GPT-2 block keys (`h.i.*`, `ln_f`; Conv1D weights are (in, out)) -> the backbone tree."""
    out = {"ln_f": w.layer_norm(prefix + "ln_f", e["ln_f"])}
    for i in range(sum(k.startswith("h_") for k in e)):
        b, eb = f"{prefix}h.{i}.", e[f"h_{i}"]
        out[f"h_{i}"] = {"norm1": w.layer_norm(b + "ln_1", eb["norm1"]), "norm2": w.layer_norm(b + "ln_2", eb["norm2"]),
                         "attn": {"qkv": w.dense(b + "attn.c_attn", eb["attn"]["qkv"], transpose=False),
                                  "proj": w.dense(b + "attn.c_proj", eb["attn"]["proj"], transpose=False)},
                         "mlp": {"fc1": w.dense(b + "mlp.c_fc", eb["mlp"]["fc1"], transpose=False),
                                 "fc2": w.dense(b + "mlp.c_proj", eb["mlp"]["fc2"], transpose=False)}}
    return out


def foresight_from_reference(w: Weights, e: dict) -> dict:
    out = {"mask_token": w.param("mask_token", e["mask_token"]),
           "obs_pred_projector": w.dense("image_decoder_obs_pred_projector", e["obs_pred_projector"]),
           "norm": w.layer_norm("image_decoder_norm", e["norm"]), "pred": w.dense("image_decoder_pred", e["pred"])}
    for j in range(sum(k.startswith("blocks_") for k in e)):
        out[f"blocks_{j}"] = w.timm_block(f"image_decoder.{j}.", e[f"blocks_{j}"])
    return out


def action_from_reference(w: Weights, e: dict) -> dict:
    return {"fc1": w.dense("action_decoder.0", e["fc1"]), "fc2": w.dense("action_decoder.2", e["fc2"]),
            "arm": w.dense("arm_action_decoder.0", e["arm"]), "gripper": w.dense("gripper_action_decoder.0", e["gripper"])}


def state_from_reference(w: Weights, e: dict) -> dict:
    return {"arm": w.dense("arm_state_encoder", e["arm"]), "gripper": w.dense("gripper_state_encoder", e["gripper"]),
            "projector": w.dense("state_projector", e["projector"])}


def trainable_from_reference(w: Weights, expected: dict, cfg: ModelConfig) -> dict:
    """Every trainable module of the reference state dict -> our tree (the encoders are not included)."""
    from seer_jax.model.heads import foresight_positions

    out = {name: w.dense(name, expected[name]) for name in PROJECTORS}
    out.update(
        state_encoder=state_from_reference(w, expected["state_encoder"]),
        perceiver_resampler=resampler_from_reference(w, expected["perceiver_resampler"]),
        backbone=gpt2_from_hf(w, expected["backbone"]),
        action_decoder=action_from_reference(w, expected["action_decoder"]),
        foresight_decoder=foresight_from_reference(w, expected["foresight_decoder"]),
        frs_tokens=w.param("obs_tokens", expected["frs_tokens"]),
        inv_tokens=w.param("action_pred_token", expected["inv_tokens"]),
        timestep_embedding=w.param("transformer_backbone_position_embedding", expected["timestep_embedding"]),
        embedding_norm=w.layer_norm("embedding_layer_norm", expected["embedding_norm"]),
    )
    for pattern, reason in DEAD.items():
        w.ignore(pattern, reason)
    if "image_decoder_position_embedding" in w:
        want = np.asarray(foresight_positions(cfg.hidden_dim, cfg.num_obs_token_per_image, cfg.num_patches))
        got_ndim = len(w.shape("image_decoder_position_embedding"))
        w.fixed("image_decoder_position_embedding", want.reshape((1,) * (got_ndim - 2) + want.shape),
                "foresight decoder's fixed sin-cos position table")
    return out


def reference_dims(w: Weights) -> dict[str, int]:
    """The model config fields a reference state dict reveals (only from the keys it has)."""
    dims: dict[str, int] = {}
    if "text_projector.weight" in w:
        dims["hidden_dim"] = w.shape("text_projector.weight")[0]
    if w.has_prefix("transformer_backbone.h.0."):
        dims["num_layers"] = w.count_indexed("transformer_backbone.h.")
    if "perceiver_resampler.latents" in w:
        dims["num_resampler_query"] = w.shape("perceiver_resampler.latents")[0]
    if "obs_tokens" in w:
        dims["num_obs_token_per_image"] = w.shape("obs_tokens")[2] // 2
    if "action_pred_token" in w:
        dims["action_pred_steps"] = w.shape("action_pred_token")[2]
    if "transformer_backbone_position_embedding" in w:
        dims["seq_len"] = w.shape("transformer_backbone_position_embedding")[1]
    return dims


def read_reference(src: str | Path, trust_pickle: bool = False) -> tuple[dict, list[str]]:
    """(model state dict without `module.`, notes) from a reference checkpoint file."""
    data = load_state_dict_file(src, trust_pickle)
    if not isinstance(data, dict):
        raise ConversionError(f"{src}: expected a dict (the reference saves {{epoch, model_state_dict, ...}}), "
                              f"got a {type(data).__name__}")
    notes = []
    if "model_state_dict" in data:
        state = data["model_state_dict"]
        if "epoch" in data:
            notes.append(f"reference epoch {data['epoch']}")
        rest = [k for k in data if k not in ("model_state_dict", "epoch")]
        if rest:
            notes.append(f"not converted: {', '.join(rest)} (a converted checkpoint starts a run, it cannot resume one)")
    elif any(k.split(".")[0] in ("transformer_backbone", "module") for k in data):
        state = data
    else:
        raise ConversionError(f"{src}: not a Seer reference checkpoint: expected 'model_state_dict' or "
                              f"'transformer_backbone.*' keys; found {list(data)[:10]}")
    if not isinstance(state, dict):
        raise ConversionError(f"{src}: model_state_dict is a {type(state).__name__}, not a state dict")
    return strip_prefix(state, "module."), notes


def load_component(path: str | Path, kind: str, cfg: ModelConfig, vocab=None, trust_pickle: bool = False) -> Converted:
    """`--mae` / `--clip`: a source file or directory, or a seer-jax checkpoint that holds the module."""
    from seer_jax.checkpoint import CheckpointError, load_checkpoint

    path = Path(path)
    if path.is_file() or is_hf_dir(path):
        if kind == "mae":
            return mae_convert.convert_mae(path, cfg, trust_pickle)
        return clip_convert.convert_clip(path, cfg, vocab, trust_pickle)
    module, names = ("vision_encoder", mae_convert.FIELDS) if kind == "mae" else ("text_encoder", clip_convert.FIELDS)
    try:
        loaded = load_checkpoint(path)
    except CheckpointError as e:
        raise ConversionError(f"--{kind} {path}: not a source file, a Hugging Face directory or a seer-jax "
                              f"checkpoint ({e})") from None
    if module not in loaded["params"]:
        raise ConversionError(f"--{kind} {path}: the seer-jax checkpoint has no {module!r} (it holds "
                              f"{sorted(loaded['params'])})")
    params = loaded["params"][module]
    check_finite(jax.device_get(params), f"--{kind} {path}: {module}")
    fields = {n: getattr(loaded["config"].model, n) for n in names}
    report = Report(str(path), "seer-jax checkpoint", converted=len(jax.tree.leaves(params)))
    extras = None
    if kind == "clip":
        from seer_jax.checkpoint import resolve

        merges, source = clip_convert.load_clip_tokenizer(resolve(path)[0], vocab, fields["text_vocab_size"])
        extras = {"merges": merges, "vocab_source": source}
    return Converted(params, fields, report, extras)


def convert_seer(src: str | Path, cfg: ModelConfig, mae: str | Path | None = None, clip: str | Path | None = None,
                 vocab: str | Path | None = None, trust_pickle: bool = False) -> Converted:
    """A reference checkpoint + MAE + CLIP -> the full parameter tree of `cfg` (extras: the tokenizer merges)."""
    state, notes = read_reference(src, trust_pickle)
    w = Weights(state, str(src), "Seer reference checkpoint")
    w.report.notes.extend(notes)
    dims = reference_dims(w)
    check_fields(dims, cfg, list(dims), f"the checkpoint {src}")
    w.report.notes.append(f"not stored in the checkpoint, taken from the config: num_heads={cfg.num_heads}, "
                          f"gripper_width={cfg.gripper_width}, mask flags")
    expected = model_shapes(cfg)
    params = trainable_from_reference(w, expected, cfg)
    components: dict[str, Converted] = {}
    for kind, given, module, prefix, names in (
            ("mae", mae, "vision_encoder", "vision_encoder.", mae_convert.FIELDS),
            ("clip", clip, "text_encoder", "clip_model.", clip_convert.FIELDS)):
        if given is not None:
            comp = load_component(given, kind, cfg, vocab, trust_pickle)
            check_fields(comp.fields, cfg, names, f"--{kind} {given}")
            components[module] = comp
            params[module] = comp.params
            w.ignore(prefix + "*", f"frozen {module} weights in the checkpoint, replaced by --{kind}")
        elif w.has_prefix(prefix):
            params[module] = (mae_convert.vit_from_timm(w, expected[module], prefix) if kind == "mae"
                              else clip_convert.text_from_openai(w, expected[module], prefix))
        else:
            w.problem(f"no {module} weights: the reference saves only trainable modules, so pass --{kind} "
                      f"(a {'MAE .pth or HF ViTMAE dir' if kind == 'mae' else 'CLIP ViT-B-32.pt or HF CLIP dir'}, "
                      f"or a seer-jax checkpoint converted from one)")
    report = w.finish()
    for module, comp in components.items():
        report.merge(comp.report, module)
    check_tree(params, expected, "params")
    if "text_encoder" in components:
        extras = components["text_encoder"].extras
    else:
        merges, source = clip_convert.load_clip_tokenizer(None, vocab, cfg.text_vocab_size)
        extras = {"merges": merges, "vocab_source": source}
        report.notes.append(f"tokenizer: {source}")
    return Converted(params, dims, report, extras)
