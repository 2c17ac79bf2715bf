"""How far the frozen MAE's features in model.vision_dtype=bfloat16 (the Seer presets' default, as the
reference) are from float32, on the `seer` shape (ViT-B/16, 224 px) with random weights and frames.

    python experiments/vision_dtype_parity.py --out experiments/results/vision_dtype_parity_cpu.json
"""

import argparse
import json
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np

from seer_jax.provenance import environment
from seer_jax.config import VISION_GELU, get_preset
from seer_jax.model.vit import MAEViT


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=4, help="random frames encoded")
    ap.add_argument("--out", required=True, help="JSON result path")
    args = ap.parse_args()
    m = get_preset("seer").model
    x = jax.random.normal(jax.random.key(1), (args.frames, m.image_size, m.image_size, 3))

    def vit(dtype):
        return MAEViT(m.patch_size, m.vit_width, m.vit_depth, m.vit_heads, m.vit_mlp_ratio, "xla", dtype, False,
                      VISION_GELU[m.vision_gelu])
    params = vit(jnp.float32).init(jax.random.key(0), x)
    f32 = np.asarray(jax.jit(vit(jnp.float32).apply)(params, x), np.float64)
    b16 = np.asarray(jax.jit(vit(jnp.bfloat16).apply)(params, x).astype(jnp.float32), np.float64)
    rel = np.linalg.norm(b16 - f32, axis=-1) / np.linalg.norm(f32, axis=-1)
    result = {**environment(), "config": {"preset": "seer", "frames": args.frames, "weights": "random normal init"},
              "relative_l2_per_token": {"median": float(np.median(rel)), "max": float(rel.max())},
              "max_abs_diff": float(np.abs(b16 - f32).max()), "max_abs_f32": float(np.abs(f32).max())}
    print(json.dumps({k: result[k] for k in ("relative_l2_per_token", "max_abs_diff")}))
    with open(args.out, "w") as f:
        json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
