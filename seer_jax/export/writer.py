"""Write the export (`seer_jax.export.format`) of a parameter tree and its config."""

from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path
from typing import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

import seer_jax
from seer_jax.provenance import source_commit
from seer_jax.config import Config, to_json
from seer_jax.export.format import FORMAT, flatten_params, step_file
from seer_jax.policy import init_cache, jitted_step, jitted_text, norm_arrays


def _abstract(tree):
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), x.dtype), tree)


def _inputs_spec(cfg, n: int, camera_shapes: Mapping[str, tuple[int, int]]) -> dict:
    m = cfg.model
    return {"rgb_static": jax.ShapeDtypeStruct((n, *camera_shapes["rgb_static"], 3), jnp.uint8),
            "rgb_gripper": jax.ShapeDtypeStruct((n, *camera_shapes["rgb_gripper"], 3), jnp.uint8),
            "state": jax.ShapeDtypeStruct((n, m.state_dim), jnp.float32),
            "text": jax.ShapeDtypeStruct((n, m.text_embed_dim), jnp.float32),
            "reset": jax.ShapeDtypeStruct((n,), jnp.bool_)}


def export_policy(params, config: Config, out_dir, *, norm_stats: Mapping | None = None,
                  norm_dataset: str | None = None,
                  batch_sizes: Sequence[int] = (1,), bf16: bool = False,
                  camera_shapes: Mapping[str, tuple[int, int]] | None = None, instructions: Sequence[str] = (),
                  instruction_features: Mapping[str, np.ndarray] | None = None,
                  temporal_ensembling: bool | None = None, ensembling_temp: float | None = None,
                  platforms: Sequence[str] | None = None, tokenizer_source: str | Path | None = None,
                  source: Mapping | None = None) -> Path:
    """Write the export of (params, config) to `out_dir` (created; must be empty or absent). Returns its path.

    `tokenizer_source`: a CLIP BPE file or a directory holding one (`seer_jax.model.tokenizer.read_bpe`),
    shipped as `tokenizer/`; needed for `instructions` (texts whose CLIP features are computed here).
    `instruction_features` {text: (E,)} are stored as given."""
    out = Path(out_dir).expanduser().absolute()
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"export directory {out} is not empty")
    m = config.model
    te = config.eval.temporal_ensembling if temporal_ensembling is None else bool(temporal_ensembling)
    temp = config.eval.ensembling_temp if ensembling_temp is None else float(ensembling_temp)
    cams = {"rgb_static": (m.image_size, m.image_size), "rgb_gripper": (m.image_size, m.image_size),
            **{k: tuple(int(x) for x in v) for k, v in (camera_shapes or {}).items()}}
    if set(cams) != {"rgb_static", "rgb_gripper"}:
        raise ValueError(f"camera_shapes keys must be rgb_static and rgb_gripper, got {sorted(cams)}")
    sizes = sorted({int(b) for b in batch_sizes} | {1})
    if sizes[0] < 1:
        raise ValueError(f"batch sizes must be >= 1, got {list(batch_sizes)}")
    if instructions and tokenizer_source is None:
        raise ValueError("precomputing instruction embeddings needs a CLIP BPE vocabulary (tokenizer_source)")
    table = {k: np.asarray(v, np.float32) for k, v in (instruction_features or {}).items()}
    bad = {k: v.shape for k, v in table.items() if v.shape != (m.text_embed_dim,)}
    if bad:
        raise ValueError(f"instruction features must be ({m.text_embed_dim},) CLIP text features, got {bad}")
    flat, param_dtype = flatten_params(params, bf16)
    if bf16:
        params = jax.tree.map(lambda x: jnp.asarray(x, jnp.bfloat16) if jnp.issubdtype(jnp.asarray(x).dtype,
                                                                                         jnp.floating) else x, params)
    norm = norm_arrays(norm_stats, norm_dataset)
    out.mkdir(parents=True, exist_ok=True)
    kw = {"platforms": list(platforms)} if platforms else {}
    files = {}
    p_spec, n_spec = _abstract(params), _abstract(norm)
    step = jitted_step(m, True, te, temp)
    for b in sizes:
        exported = jax.export.export(step, **kw)(p_spec, n_spec, _abstract(init_cache(m, b)),
                                                 _inputs_spec(config, b, cams))
        files[f"step_b{b}"] = step_file(b)
        (out / files[f"step_b{b}"]).write_bytes(exported.serialize())
    tokens_spec = jax.ShapeDtypeStruct((1, m.text_context), jnp.int32)
    text_export = jax.export.export(jitted_text(m), **kw)(p_spec, tokens_spec)
    (out / "text_encoder.jaxexport").write_bytes(text_export.serialize())
    files["text_encoder"] = "text_encoder.jaxexport"
    np.savez(out / "params.npz", **flat)
    files["params"] = "params.npz"
    if tokenizer_source is not None:
        from seer_jax.model.tokenizer import load_tokenizer, read_bpe, write_vocab

        vocab = write_vocab(out / "tokenizer", read_bpe(tokenizer_source)[0])
        files["tokenizer"] = str(vocab.relative_to(out))
    if instructions:
        texts = sorted(set(instructions) - set(table))
        feats = jitted_text(m)(params, jnp.asarray(load_tokenizer(out / "tokenizer")(texts)))
        table.update(zip(texts, np.asarray(feats, np.float32)))
    if table:
        texts = sorted(table)
        np.savez(out / "instructions.npz", texts=np.asarray(texts, dtype=str),
                 features=np.stack([table[t] for t in texts]))
        files["instructions"] = "instructions.npz"
    (out / "config.json").write_text(to_json(config))
    (out / "norm_stats.json").write_text(json.dumps(norm_stats, indent=2, sort_keys=True))
    manifest = {
        "format": FORMAT,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "versions": {"seer_jax": seer_jax.__version__, "jax": jax.__version__, "git_commit": source_commit()[0]},
        "platforms": list(platforms) if platforms else [jax.default_backend()],
        "source": dict(source or {}),
        "config_name": config.name,
        "batch_sizes": sizes,
        "camera_shapes": {k: list(v) for k, v in cams.items()},
        "temporal_ensembling": te,
        "ensembling_temp": temp,
        "param_dtype": param_dtype,
        "norm_dataset": norm_dataset,
        "files": files,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return out
