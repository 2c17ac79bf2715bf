"""Where the train step's time goes: each part of Seer timed on its own at the train step's shapes.

  python experiments/gpu/train_breakdown.py --out $OUT/train_breakdown.json [--batch-size 64] [override ...]

Each part is jitted alone with random weights and inputs of the shapes it sees in a `seer` train step at
batch B (K frames, two views): the frozen parts forward only (MAE over B*K*2 frames, the CLIP text
tower), the trainable parts forward + backward (the perceiver resampler over B*K*2 frames, the GPT-2
backbone over B sequences of K*T tokens with the Seer mask, the foresight decoder over B*K*2 [FRS]
groups), and the AdamW update of the trainable parameters. Per part: median ms of `--steps` calls after
warm-up, compile time, the compiled program's temporary buffer bytes (XLA's memory analysis on the device
it runs on), FLOPs counted on the part's HLO lowered for CPU, and the TFLOP/s they imply. The JSON is
rewritten after every part, so a cut-short run keeps what it measured.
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

from seer_jax.bench import counted_flops, step_stats, time_steps
from seer_jax.config import get_preset, override, to_dict
from seer_jax.model import attention_mask
from seer_jax.model.seer import Seer, init_params, split_frozen
from seer_jax.train.optimizer import make_optimizer
from seer_jax.train.state import training_model_config
from seer_jax.provenance import environment


def cpu_flops(fn, *args) -> float | None:
    """FLOPs of jit(fn) on `args`' shapes, lowered for one CPU device (GPU cost analysis reports none)."""
    cpu = jax.sharding.SingleDeviceSharding(jax.devices("cpu")[0])
    spec = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=cpu), args)
    return counted_flops(jax.jit(fn).lower(*spec))


def parts(cfg, b: int):
    """{name: (fn, args)}: each part of the step at batch `b`, on the default device."""
    m = cfg.model
    model = Seer(m)
    params = init_params(m, jax.random.key(0))
    trainable, _ = split_frozen(params)
    cdt, vdt = jnp.dtype(m.compute_dtype), jnp.dtype(m.vision_dtype)
    k, d, n = m.seq_len, m.hidden_dim, b * m.seq_len * 2
    lay = attention_mask.layout_of(m)
    rng = np.random.default_rng(0)
    normal = lambda *shape, dtype=jnp.float32: jnp.asarray(rng.normal(size=shape), dtype)  # noqa: E731

    def fwd_bwd(name, x, *extra, input_grad=True):
        """Forward + backward of submodule `name` of Seer: grads for its params, and for its input where
        the step needs them (not for the resampler, whose input is the frozen MAE's output)."""
        def loss(p, x):
            y = model.apply({"params": {**params, name: p}}, x, *extra,
                            method=lambda mdl, *a: getattr(mdl, name)(*a), rngs={"dropout": jax.random.key(1)})
            return jnp.mean(jnp.square(y.astype(jnp.float32)))
        return jax.jit(jax.value_and_grad(loss, argnums=(0, 1) if input_grad else 0)), (params[name], x)

    out = {}
    images = normal(b, k, 2, m.image_size, m.image_size, 3, dtype=vdt)
    out["mae_forward"] = (jax.jit(lambda p, x: model.apply({"params": p}, x, method=Seer.vision_features)),
                          (params, images))
    tokens = jnp.zeros((b, m.text_context), jnp.int32).at[:, 0].set(49406).at[:, 1].set(49407)
    out["text_forward"] = (jax.jit(lambda p, t: model.apply({"params": p}, t, method=Seer.encode_text)),
                           (params, tokens))
    out["resampler_fwd_bwd"] = fwd_bwd("perceiver_resampler", normal(n, m.num_patches, m.vit_width, dtype=cdt),
                                       input_grad=False)
    mask = jnp.asarray(attention_mask.build_mask(m, seq_len=k))
    out["backbone_fwd_bwd"] = fwd_bwd("backbone", normal(b, k * lay.tokens_per_step, d, dtype=cdt), mask,
                                      False)  # deterministic=False: dropout on, as in training
    out["foresight_decoder_fwd_bwd"] = fwd_bwd("foresight_decoder",
                                               normal(n, m.num_obs_token_per_image, d, dtype=cdt))
    optimizer = make_optimizer(cfg.train)
    grads = jax.tree.map(lambda x: jnp.full_like(x, 1e-3), trainable)

    def update(p, s, g):
        u, s = optimizer.update(g, s, p)
        return optax.apply_updates(p, u), s

    out["adamw_update"] = (jax.jit(update, donate_argnums=(0, 1)), (trainable, optimizer.init(trainable), grads))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--preset", default="seer")
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("override", nargs="*", help="config overrides section.field=value")
    args = ap.parse_args(argv)
    cfg = override(get_preset(args.preset), list(args.override))
    cfg = replace(cfg, model=training_model_config(cfg))  # the compute dtype of `train.precision`
    result = {"benchmark": "train_breakdown", **environment(),
              "config": {"preset": cfg.name, "batch_size": args.batch_size, "overrides": list(args.override),
                         "full": to_dict(cfg)}, "parts": {}}
    out = Path(args.out)
    t0 = time.perf_counter()
    for name, (fn, fargs) in parts(cfg, args.batch_size).items():
        holder = {"args": fargs}
        c0 = time.perf_counter()
        compiled = fn.lower(*fargs).compile()
        compile_s = time.perf_counter() - c0
        memory = compiled.memory_analysis()

        def run():
            res = compiled(*holder["args"])
            if name == "adamw_update":  # donated: feed the outputs back
                holder["args"] = (*res, holder["args"][2])
            return res

        times = time_steps(run, args.steps, args.warmup)
        try:  # a part built with cuDNN attention does not lower for CPU: no count for it
            flops = cpu_flops(fn, *fargs) if name != "adamw_update" else None
        except Exception:  # noqa: BLE001
            flops = None
        med = float(np.median(times))
        part = {**step_stats(times, (10, 90)), "compile_s": compile_s,
                "temp_bytes": getattr(memory, "temp_size_in_bytes", None),
                "flops": flops, "tflops_per_s": flops / med / 1e12 if flops else None}
        result["parts"][name] = part
        result["elapsed_s"] = time.perf_counter() - t0
        out.write_text(json.dumps(result, indent=1))
        print(f"[{result['elapsed_s']:7.1f} s] {name}: {json.dumps(part)}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
