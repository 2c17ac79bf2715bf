"""Data-pipeline throughput on this machine, all cores: windows/s for K=10, L=13, two 224x224 views.

    python experiments/gpu/data_throughput.py OUT.json [--seconds 60] [--episodes 96] [--batch 256] ...

Generates a synthetic playtable-schema RLDS set (textured JPEG frames) in a temp dir, then runs
`seer_jax.data_bench` (the same code as `seer-jax bench data`) and writes JSON with the CPU count,
versions, configuration and git commit. Needs only CPU: TensorFlow (tensorflow-cpu) and
tensorflow-datasets may come from PYTHONPATH (e.g. wheels unpacked to /tmp/site); the GPU is hidden
from this process. Run from anywhere; the repository root is put on sys.path.
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ["CUDA_VISIBLE_DEVICES"] = ""  # this measures the CPU pipeline; TensorFlow must not see a GPU
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)

from seer_jax import data_bench as bench  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out_json", help="where to write the result JSON")
    bench.add_arguments(p, with_out=False)
    p.set_defaults(episodes=96, batch=256, seconds=60.0)
    args = p.parse_args(argv)
    args.out = args.out_json
    report = bench.run(args)
    r = report["result"]
    print(f"{r['windows_per_s']} windows/s with {report['device']['workers']} workers on "
          f"{report['device']['cpu_count']} CPUs (decode {r['decode_frames_per_s']} frames/s, assemble "
          f"{r['assemble_windows_per_s']} windows/s); wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
