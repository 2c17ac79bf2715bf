"""How well a model's instruction representation separates the playtable tasks, without running a policy.

For each task, its paraphrases (`seer_jax.envs.tasks.PARAPHRASES`) go through the model's text encoder and
`text_projector` (the [LANG] token the backbone reads). Reported:
  * `cosine`: the tasks x tasks cosine of the evaluation instructions' [LANG] tokens (the first paraphrase,
    as `eval sim` asks); `max_offdiag_cosine` is the closest pair of different tasks;
  * `heldout_paraphrase_accuracy`: each paraphrase assigned to the nearest task centroid (cosine) of the
    other paraphrases, its own left out: how far the representation generalises to an unseen wording.
A representation a policy can follow has a low `max_offdiag_cosine` and an accuracy near 1.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def lang_tokens(params: dict, model_cfg, texts: list[str]) -> np.ndarray:
    """texts -> their [LANG] tokens (N, D) under `params`."""
    import jax

    from seer_jax.model.seer import Seer
    from seer_jax.model.tokenizer import load_tokenizer

    ids = np.asarray(load_tokenizer()(texts), np.int32)
    fn = jax.jit(lambda p, t: Seer(model_cfg).apply({"params": p}, t, method=lambda m, x: m.encode_text(text_tokens=x)))
    return np.asarray(fn(params, ids), np.float64)


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-12)


def probe(params: dict, model_cfg, tasks: list[str]) -> dict:
    from seer_jax.envs.tasks import PARAPHRASES

    texts = [(t, p) for t in tasks for p in PARAPHRASES[t]]
    feats = _unit(lang_tokens(params, model_cfg, [p for _, p in texts]))
    owner = np.array([tasks.index(t) for t, _ in texts])
    first = np.array([np.flatnonzero(owner == i)[0] for i in range(len(tasks))])
    cos = feats[first] @ feats[first].T
    correct = 0
    for j in range(len(texts)):
        others = np.arange(len(texts)) != j
        centroids = _unit(np.stack([feats[others & (owner == i)].mean(0) for i in range(len(tasks))]))
        correct += int(np.argmax(centroids @ feats[j]) == owner[j])
    off = cos[~np.eye(len(tasks), dtype=bool)]
    return {"tasks": tasks, "cosine": np.round(cos, 4).tolist(), "max_offdiag_cosine": float(off.max()),
            "mean_offdiag_cosine": float(off.mean()), "heldout_paraphrase_accuracy": correct / len(texts),
            "num_paraphrases": len(texts)}


def run(args: argparse.Namespace) -> int:
    from seer_jax.provenance import environment
    from seer_jax.cli import preset_config, refuse_overrides
    from seer_jax.config import to_dict
    from seer_jax.envs.tasks import TASKS

    if args.checkpoint:
        refuse_overrides(args, "eval language")
        from seer_jax.checkpoint import load_checkpoint

        ckpt = load_checkpoint(args.checkpoint, args.step)
        params, cfg, source = ckpt["params"], ckpt["config"], str(Path(args.checkpoint).absolute())
    else:
        import jax

        from seer_jax.model.seer import init_params

        cfg = preset_config(args.preset, args.overrides, "eval language")
        params, source = init_params(cfg.model, jax.random.key(args.seed)), f"random init of {args.preset}, seed {args.seed}"
    tasks = list(TASKS) if args.tasks == "all" else args.tasks.split(",")
    result = {**environment(), "source": source, "text_encoder": cfg.model.text_encoder,
              "config": to_dict(cfg), **probe(params, cfg.model, tasks)}
    print(f"{source}: max cosine between two tasks' instructions {result['max_offdiag_cosine']:.3f} "
          f"(mean {result['mean_offdiag_cosine']:.3f}); held-out paraphrases to the right task "
          f"{result['heldout_paraphrase_accuracy']:.1%} of {result['num_paraphrases']}")
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=2))
    return 0


def add_parser(sub) -> None:
    from seer_jax.cli import add_preset_arguments

    p = sub.add_parser("language", help="how well a model's [LANG] token separates the tasks' instructions",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="a checkpoint or run directory")
    add_preset_arguments(p, "a preset at random init (the untrained baseline)", group=src,
                         overrides_help="with --preset: config overrides section.field=value")
    p.add_argument("--step", type=int, default=None, help="checkpoint step (default: the latest)")
    p.add_argument("--seed", type=int, default=0, help="init seed with --preset")
    p.add_argument("--tasks", default="all", help="comma-separated playtable tasks, or 'all' (default)")
    p.add_argument("--out", default=None, help="write the result as JSON here")
    p.set_defaults(func=run)
