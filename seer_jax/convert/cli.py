"""`seer-jax convert mae|clip|seer SRC OUT`: PyTorch checkpoints -> seer-jax checkpoints (see docs/convert.md)."""

from __future__ import annotations

import argparse
import time
from dataclasses import replace


def _config(args):
    from seer_jax.cli import preset_config

    return preset_config(args.preset, args.set or [], f"convert {args.kind}")


def _run(args: argparse.Namespace) -> int:
    from seer_jax.convert.output import save_converted

    start = time.perf_counter()
    cfg = _config(args)
    if args.kind == "mae":
        from seer_jax.convert.mae import convert_mae

        conv = convert_mae(args.src, cfg.model, args.trust_pickle)
        params, merges = {"vision_encoder": conv.params}, None
    elif args.kind == "clip":
        from seer_jax.convert.clip import convert_clip

        conv = convert_clip(args.src, cfg.model, args.vocab, args.trust_pickle)
        params, merges = {"text_encoder": conv.params}, conv.extras["merges"]
    else:
        from seer_jax.convert.seer import convert_seer

        conv = convert_seer(args.src, cfg.model, args.mae, args.clip, args.vocab, args.trust_pickle)
        params, merges = conv.params, conv.extras["merges"]
    cfg = replace(cfg, model=replace(cfg.model, **conv.fields))
    step_dir = save_converted(args.out, params, cfg, conv.report, merges)
    print(conv.report.summary())
    print(f"wrote {step_dir} in {time.perf_counter() - start:.1f} s; inspect it with: "
          f"seer-jax info --checkpoint {args.out}")
    return 0


def run(args: argparse.Namespace) -> int:
    from seer_jax.checkpoint import CheckpointError
    from seer_jax.convert.weights import ConversionError

    try:
        return _run(args)
    except (ConversionError, CheckpointError, KeyError, ValueError) as e:
        message = e.args[0] if isinstance(e, KeyError) and e.args else e
        raise SystemExit(f"seer-jax convert {args.kind}: {message}") from None


def register(subparsers, name: str, help_text: str) -> None:
    parser = subparsers.add_parser(name, help=help_text, description=__doc__.splitlines()[0])
    kinds = parser.add_subparsers(dest="kind", metavar="KIND", required=True)
    specs = {
        "mae": "an MAE ViT: facebookresearch .pth (dict with 'model', timm keys) or a Hugging Face ViTMAE directory",
        "clip": "the CLIP text tower: OpenAI's TorchScript ViT-B-32.pt or a Hugging Face CLIP directory; "
                "the tokenizer is saved beside it",
        "seer": "a reference Seer training checkpoint (<epoch>.pth), completed with --mae and --clip",
    }
    for kind, text in specs.items():
        p = kinds.add_parser(kind, help=text, description=text)
        p.add_argument("src", help="the source file or directory")
        p.add_argument("out", help="the seer-jax checkpoint directory to write (step 0)")
        p.add_argument("--preset", default="seer", help="the model preset the weights belong to (default: seer)")
        p.add_argument("--set", action="append", metavar="SECTION.FIELD=VALUE",
                       help="override a config field, e.g. --set model.seq_len=14 (repeatable)")
        p.add_argument("--trust-pickle", action="store_true",
                       help="allow pickles with arbitrary Python objects (only for files you trust)")
        if kind in ("clip", "seer"):
            p.add_argument("--vocab", help="the CLIP BPE file (default: the source's tokenizer files, "
                                           "$SEER_JAX_CLIP_VOCAB, or open-clip-torch's copy)")
        if kind == "seer":
            p.add_argument("--mae", help="MAE source (as for `convert mae`) or a seer-jax checkpoint holding it")
            p.add_argument("--clip", help="CLIP source (as for `convert clip`) or a seer-jax checkpoint holding it")
        p.set_defaults(func=run, kind=kind)
