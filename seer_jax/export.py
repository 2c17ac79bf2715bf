"""`seer-jax export`: a self-contained policy artifact that runs with jax and numpy only.

  seer-jax export --checkpoint CKPT [--step N] --out DIR [--bf16] [--batch-size N] [--instructions FILE]
  seer-jax export --preset NAME --random-init [--seed S] --out DIR [...]

Layout of DIR (`seer_jax.serve.runtime.load_export` reads it; docs/serving.md describes it):
  manifest.json        format, versions, source, batch sizes, camera shapes, execution mode, param dtype
  config.json          the full seer_jax config (`seer_jax.config.to_json`)
  norm_stats.json      the checkpoint's action normalisation stats (null: identity; manifest norm_dataset
                       names the dataset used when they describe several)
  params.npz           the parameter tree, keys joined by "/"; bfloat16 leaves stored as their uint16 bits
  step_b{B}.jaxexport  `jax.export`-serialised StableHLO of the cached-history control step
                       step(params, norm, cache, inputs) -> (outputs, cache), one per batch size B
  text_encoder.jaxexport  text(params, token_ids (1, 77) int32) -> CLIP text features (1, E)
  tokenizer/           the CLIP BPE file, when one is available (the checkpoint's or the installed one)
  instructions.npz     texts (M,) and their precomputed CLIP features (M, E), from --instructions
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
from pathlib import Path
from typing import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

import seer_jax
from seer_jax.provenance import source_commit
from seer_jax.cli import preset_config, refuse_overrides
from seer_jax.config import Config, to_json
from seer_jax.policy import init_cache, jitted_step, jitted_text, norm_arrays, warn_if_no_stats
from seer_jax.serve.runtime import FORMAT


def flatten_params(params, bf16: bool = False) -> tuple[dict[str, np.ndarray], str]:
    """{"a/b/kernel": array} of the tree, floating leaves cast to bfloat16 (stored as uint16 bits) with `bf16`."""
    flat = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]:
        key = "/".join(str(p.key) for p in path)
        x = np.asarray(leaf)
        if bf16 and np.issubdtype(x.dtype, np.floating):
            x = np.asarray(jnp.asarray(x, jnp.bfloat16)).view(np.uint16)
        elif x.dtype == jnp.bfloat16:
            raise ValueError(f"parameter {key} is already bfloat16; pass bf16=True to store a bfloat16 export")
        flat[key] = x
    return flat, ("bfloat16" if bf16 else "float32")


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
        files[f"step_b{b}"] = f"step_b{b}.jaxexport"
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


def _tokenizer_source(checkpoint: str | None) -> Path | None:
    """The BPE vocabulary to ship: the checkpoint's `tokenizer/`, else the installed one; None when none is found."""
    from seer_jax.model.tokenizer import TokenizerError, find_vocab

    if checkpoint is not None:
        for candidate in (Path(checkpoint) / "tokenizer", Path(checkpoint).parent / "tokenizer"):
            if candidate.is_dir():
                return candidate
    try:
        return find_vocab()
    except TokenizerError:
        return None


def run(args: argparse.Namespace) -> int:
    if bool(args.checkpoint) == bool(args.preset):
        raise SystemExit("seer-jax export: give exactly one of --checkpoint CKPT and --preset NAME --random-init")
    cams = {}
    if args.camera_size:
        if len(args.camera_size) not in (2, 4):
            raise SystemExit("seer-jax export: --camera-size takes H W (both views) or H W H' W' (static, gripper)")
        size = args.camera_size
        cams = {"rgb_static": tuple(size[:2]), "rgb_gripper": tuple(size[2:] or size)}
    instructions = []
    if args.instructions:
        try:
            instructions = [t.strip() for t in Path(args.instructions).read_text().splitlines() if t.strip()]
        except OSError as e:
            raise SystemExit(f"seer-jax export: cannot read --instructions: {e}")
    if args.preset:
        if not args.random_init:
            raise SystemExit("seer-jax export: --preset needs --random-init (untrained weights, for testing a setup)")
        from seer_jax.model.seer import init_params

        config = preset_config(args.preset, args.overrides, "export")
        params, norm_stats = init_params(config.model, jax.random.key(args.seed)), None
        source = {"preset": args.preset, "random_init": True, "seed": args.seed}
    else:
        from seer_jax.train.checkpoint import CheckpointError, load_checkpoint

        refuse_overrides(args, "export")
        try:
            ckpt = load_checkpoint(args.checkpoint, args.step)
        except CheckpointError as e:
            raise SystemExit(f"seer-jax export: {e}")
        params, config, norm_stats = ckpt["params"], ckpt["config"], ckpt["norm_stats"]
        warn_if_no_stats(config, norm_stats, args.checkpoint)
        source = {"checkpoint": str(Path(args.checkpoint).absolute()), "step": ckpt["step"]}
    tokenizer = _tokenizer_source(args.checkpoint)
    try:
        out = export_policy(params, config, args.out, norm_stats=norm_stats, norm_dataset=args.dataset,
                            batch_sizes=[1, *args.batch_size],
                            bf16=args.bf16, camera_shapes=cams, instructions=instructions,
                            temporal_ensembling=args.temporal_ensembling, ensembling_temp=args.ensembling_temp,
                            platforms=args.platforms.split(",") if args.platforms else None,
                            tokenizer_source=tokenizer, source=source)
    except (ValueError, FileExistsError) as e:
        raise SystemExit(f"seer-jax export: {e}")
    manifest = json.loads((out / "manifest.json").read_text())
    print(f"exported {config.name} to {out}: batch sizes {manifest['batch_sizes']}, params {manifest['param_dtype']}, "
          f"{'temporal ensembling' if manifest['temporal_ensembling'] else 'first action'}, "
          f"tokenizer {'yes' if tokenizer else 'no'}, {len(set(instructions))} precomputed instructions")
    return 0
