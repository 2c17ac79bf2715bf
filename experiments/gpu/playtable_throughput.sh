#!/usr/bin/env bash
# Playtable throughput on the GPU machine: mujoco/mjx (and warp-lang, if carried) installed under /tmp/site.
set -euo pipefail; cd "$(dirname "$0")/../.."; PYTHONPATH=/tmp/site:${PYTHONPATH:-} python3 experiments/gpu/playtable_throughput.py "$@"
