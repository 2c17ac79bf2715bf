"""The work of `seer-jax export` (its parser is `seer_jax.serve.cli.register_export`): a checkpoint, or a preset
with random weights, -> `writer.export_policy`.

  seer-jax export --checkpoint CKPT [--step N] --out DIR [--bf16] [--batch-size N] [--instructions FILE]
  seer-jax export --preset NAME --random-init [--seed S] --out DIR [...]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax

from seer_jax.cli import preset_config, refuse_overrides
from seer_jax.export.writer import export_policy
from seer_jax.policy import warn_if_no_stats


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
        from seer_jax.checkpoint import CheckpointError, load_checkpoint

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
