"""Why the AdamW update of Seer's trainable parameters takes milliseconds: timed and profiled by variant.

  python experiments/gpu/optimizer_update.py --out $OUT/optimizer_update.json [--preset seer] [override ...]

The update alone (no model), jitted with the parameters and the optimizer state donated, on the trainable
tree of the preset (random init) and gradients of the same shapes. Variants:
  configured   `seer_jax.train.optimizer.make_optimizer` (the global-norm clip, then AdamW)
  no_clip      AdamW alone (`train.grad_clip=0`)
  flattened    the configured optimizer with `train.flat_optimizer=true` (`optax.flatten`: every tensor
               raveled into one vector, so the update runs as a few large kernels instead of a few per tensor)
Per variant: median ms of `--steps` calls, the launching ops of the compiled program
(`seer_jax.bench.device_ops`) and a profile of `--profile` calls (`seer_jax.device_profile`: kernels per
call, their time, the device's busy time and the gaps). The JSON is rewritten after every variant.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from seer_jax.bench import device_ops, profile, step_stats, time_steps
from seer_jax.config import get_preset, override, to_dict
from seer_jax.model.seer import init_params, split_frozen
from seer_jax.train.optimizer import make_optimizer
from seer_jax.provenance import environment


def variants(tcfg) -> dict[str, optax.GradientTransformation]:
    return {"configured": make_optimizer(tcfg),
            "no_clip": make_optimizer(replace(tcfg, grad_clip=0.0)),
            "flattened": make_optimizer(replace(tcfg, flat_optimizer=True))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--preset", default="seer")
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--profile", type=int, default=5, metavar="CALLS")
    ap.add_argument("override", nargs="*", help="config overrides section.field=value")
    args = ap.parse_args(argv)
    cfg = override(get_preset(args.preset), list(args.override))
    trainable, _ = split_frozen(init_params(cfg.model, jax.random.key(0)))
    leaves = jax.tree.leaves(trainable)
    result = {"benchmark": "optimizer_update", **environment(),
              "config": {"preset": cfg.name, "overrides": list(args.override), "full": to_dict(cfg)},
              "parameters": int(sum(x.size for x in leaves)), "tensors": len(leaves), "variants": {}}
    out = Path(args.out)
    for name, optimizer in variants(cfg.train).items():
        grads = jax.tree.map(lambda x: jnp.full_like(x, 1e-3), trainable)

        def update(p, s, g, optimizer=optimizer):
            u, s = optimizer.update(g, s, p)
            return optax.apply_updates(p, u), s

        fn = jax.jit(update, donate_argnums=(0, 1))
        holder = {"args": (jax.tree.map(jnp.copy, trainable), optimizer.init(trainable), grads)}
        c0 = time.perf_counter()
        compiled = fn.lower(*holder["args"]).compile()
        compile_s = time.perf_counter() - c0

        def run(compiled=compiled, holder=holder):
            p, s = compiled(*holder["args"])
            holder["args"] = (p, s, holder["args"][2])
            return p

        times = time_steps(run, args.steps, args.warmup)
        row = {**step_stats(times, (10, 90)), "compile_s": compile_s,
               "launching_ops": device_ops(compiled)["launching"],
               "profile": profile(compiled, run, args.profile) if args.profile else {}}
        result["variants"][name] = row
        out.write_text(json.dumps(result, indent=1))
        print(f"{name}: {row['step_ms_median']:.3f} ms, {row['launching_ops']} ops, "
              f"profile {json.dumps({k: v for k, v in row['profile'].items() if k.endswith('call')})}", flush=True)
    # The variants must agree: one update from the same start at the peak LR (no warmup, where the first
    # update is zero), compared with the configured one. no_clip differs only through Adam's epsilon.
    start = (trainable, grads)
    ref = None
    for name, optimizer in variants(replace(cfg.train, warmup_steps=0)).items():
        p = jax.jit(lambda p, g, o=optimizer: optax.apply_updates(p, o.update(g, o.init(p), p)[0]))(*start)
        flat = np.concatenate([np.asarray(x, np.float64).ravel() for x in jax.tree.leaves(p)])
        ref = flat if ref is None else ref
        result["variants"][name]["max_abs_diff_vs_configured"] = float(np.max(np.abs(flat - ref)))
    out.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
