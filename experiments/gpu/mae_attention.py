"""The frozen MAE's forward by attention path: XLA, cuDNN padded to even lengths, cuDNN at the odd length.

  python experiments/gpu/mae_attention.py OUT.json [--frames 1280]

ViT-B/16 at 224 px has 1 + 196 = 197 tokens. Through cuDNN, every block pads odd lengths to even ones for
cuDNN's backward kernel (`layers.even_length_attention`), the frozen MAE too, though it is never
differentiated. This times the MAE alone at the train step's frame count (B=64 x K=10 x 2 views), in one
process, each path compiled alone: median of `--steps` calls after one, frames/s, and the relative error
of each path's features against XLA's. The odd-length row replaces the padding with the plain call; one
row also runs the tanh approximation of GELU instead of the exact one (`model.vision_gelu=tanh`), to show
what the exact GELU costs. A path that fails (cuDNN without a GPU) is recorded with its error.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from seer_jax import bench, provenance  # noqa: E402
from seer_jax.model import layers, vit  # noqa: E402

from fp8_gemms import time_forward  # noqa: E402  (experiments/gpu, beside this file)


def odd_length_attention(q, k, v, mask=None, *, implementation: str = "cudnn"):
    """cuDNN at the lengths given (forward only), in place of `layers.even_length_attention`."""
    return jax.nn.dot_product_attention(q, k, v, mask=mask, implementation=implementation)


def measure(params, x, impl: str, ref=None, steps: int = 10, activation: str = "gelu"):
    """`time_forward` of the MAE with attention `impl` and `activation`; a path that fails is recorded."""
    try:
        f = jax.jit(vit.MAEViT(impl=impl, dtype=jnp.bfloat16, activation=activation).apply)
        return time_forward(f, params, x, steps, ref, "xla")
    except Exception as e:  # noqa: BLE001 - recorded: cuDNN needs a GPU
        return {"error": f"{type(e).__name__}: {str(e)[:300]}"}, None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--frames", type=int, default=1280)
    ap.add_argument("--image-size", type=int, default=224)
    ap.add_argument("--steps", type=int, default=10)
    args = ap.parse_args(argv)
    s = args.image_size
    x = jnp.asarray(np.random.default_rng(1).normal(size=(args.frames, s, s, 3)), jnp.bfloat16)
    params = jax.jit(vit.MAEViT().init)(jax.random.key(0), x[:1])
    rows = {}
    rows["xla"], ref = measure(params, x, "xla", steps=args.steps)
    rows["cudnn_padded_to_even"], _ = measure(params, x, "cudnn", ref, args.steps)  # what Seer runs
    padded = layers.even_length_attention
    layers.even_length_attention = odd_length_attention
    rows["cudnn_odd_length"], _ = measure(params, x, "cudnn", ref, args.steps)
    rows["cudnn_odd_length_tanh_gelu"], _ = measure(params, x, "cudnn", ref, args.steps, "gelu_tanh")
    layers.even_length_attention = padded
    report = {"benchmark": "mae_attention", **provenance.environment(),
              "config": {"model": "MAEViT ViT-B/16", "image_size": s, "frames": args.frames, "dtype": "bfloat16",
                         "tokens": 1 + (s // 16) ** 2, "steps": args.steps},
              "runs": rows}
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(report, f, indent=1)
    print(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
