"""Does XLA run the MAE's projections as FP8 matmuls? The compiled HLO's GEMM calls, and frames/s.

    python experiments/gpu/fp8_gemms.py OUT.json [--frames 256]

Compiles `MAEViT` (ViT-B/16, 224 px, bf16, random weights) forward three ways: plain bf16; `fp8=True`
(`model.vision_fp8`: both operands of each projection through `layers.fp8_round_trip`, the pattern
XLA's GPU GEMM rewriter is meant to turn into FP8 cuBLASLt calls); and float8_e4m3fn operands handed
straight to `lax.dot_general` with the scales applied after. For each it counts the custom-call targets
of the optimised HLO (an FP8 GEMM is `__cublas$lt$matmul$f8`) and lines whose custom call has an f8
operand, and times the median of 10 calls. Writes JSON with device, versions, config and commit.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from seer_jax import bench, provenance  # noqa: E402
from seer_jax.model import layers, vit  # noqa: E402


def explicit_fp8_dot_general(lhs, rhs, dimension_numbers, precision=None, preferred_element_type=None):
    """float8_e4m3fn operands (one dynamic scale each) straight into dot_general, rescaled after."""
    def quantise(x):
        amax = jnp.max(jnp.abs(x)).astype(jnp.float32)
        scale = jnp.where(amax > 0, amax / layers.E4M3_MAX, 1.0)
        q = jnp.clip(x.astype(jnp.float32) / scale, -layers.E4M3_MAX, layers.E4M3_MAX)
        return q.astype(jnp.float8_e4m3fn), scale

    (ql, sl), (qr, sr) = quantise(lhs), quantise(rhs)
    y = jax.lax.dot_general(ql, qr, dimension_numbers, preferred_element_type=jnp.float32)
    return (y * (sl * sr)).astype(preferred_element_type or lhs.dtype)


def time_forward(f, params, x, steps: int, ref=None, ref_name: str = "bf16") -> tuple[dict, jax.Array]:
    """Time the MAE forward `f(params, x)`: its first call (compile included), then the median of `steps`
    calls; ms, frames/s and, against the features `ref`, the relative error (Frobenius). Shared by the MAE
    experiments (this one, mae_attention.py)."""
    t = time.perf_counter()
    out = f(params, x).block_until_ready()
    first_s = time.perf_counter() - t
    ms = 1e3 * float(np.median(bench.time_steps(lambda: f(params, x), steps, warmup=0)))
    row = {"ms_median": round(ms, 3), "frames_per_s": round(x.shape[0] / ms * 1e3, 1), "compile_s": round(first_s, 1)}
    if ref is not None:
        a, b = np.asarray(ref, np.float32), np.asarray(out, np.float32)
        row[f"rel_err_vs_{ref_name}"] = float(np.linalg.norm(a - b) / np.linalg.norm(a))
    return row, out


def measure(params, x, fp8: bool, ref=None) -> tuple[dict, jax.Array]:
    f = jax.jit(vit.MAEViT(dtype=jnp.bfloat16, fp8=fp8).apply)
    hlo = f.lower(params, x).compile().as_text()
    targets = re.findall(r'custom_call_target="([^"]+)"', hlo)
    f8_lines = [line for line in hlo.splitlines() if "custom-call" in line and "f8e4m3" in line]
    row, out = time_forward(f, params, x, 10, ref)
    return {"custom_call_targets": {k: targets.count(k) for k in sorted(set(targets))},
            "custom_calls_with_f8_operands": len(f8_lines), **row}, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--frames", type=int, default=256)
    args = ap.parse_args(argv)
    x = jnp.asarray(np.random.default_rng(1).normal(size=(args.frames, 224, 224, 3)), jnp.bfloat16)
    params = jax.jit(vit.MAEViT().init)(jax.random.key(0), x[:1])
    results = {}
    results["bf16"], ref = measure(params, x, False)
    results["round_trip_fp8"], _ = measure(params, x, True, ref)
    vit.fp8_dot_general = explicit_fp8_dot_general  # what MAEViT(fp8=True) calls
    results["explicit_fp8_operands"], _ = measure(params, x, True, ref)
    report = {"benchmark": "fp8_gemms", **provenance.environment(),
              "config": {"model": "MAEViT ViT-B/16", "image_size": 224, "frames": args.frames, "dtype": "bfloat16"},
              "results": results}
    with open(args.out, "w") as f:
        json.dump(report, f, indent=1)
    print(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
