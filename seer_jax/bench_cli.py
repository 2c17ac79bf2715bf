"""`seer-jax bench train | infer | flops | data`: measured throughput, written as JSON.

Every figure is measured on the machine that runs the command: a warm-up, then the median of timed steps,
each synchronised with `block_until_ready`. The JSON records device, versions, config and git commit, so
numbers are compared only within one run on one card.

  train  the sharded train step (data loading excluded: batches are random arrays already on the devices);
         samples/s, step ms, peak device memory, MFU from the compiled step's counted FLOPs
  infer  one policy control step (the jitted pure step `seer_jax.policy` runs) at B=1 or a batch, with the
         history cache (encodes only the newest frame) or without (re-encodes the K-frame window, as the
         reference); step ms percentiles, steps/s, peak device memory, compile time, counted FLOPs
  flops  FLOPs of one train step, counted on its HLO lowered for the CPU (nothing runs)
  data   windows/s of the data pipeline (see seer_jax.data_bench)

`train` and `infer` take `--profile CALLS`: after timing, CALLS more calls run under jax.profiler, and the
JSON gains where the device time went (`seer_jax.device_profile`: kernels per call, busy time, the gaps
between kernels, by kernel and by Seer module).
"""

from __future__ import annotations

import argparse

from seer_jax.cli import add_preset_arguments, lazy

# The parsers only: the measurements live in `seer_jax.bench` (JAX), imported when a command runs.


def _config_args(p: argparse.ArgumentParser, batch_size: int) -> None:
    add_preset_arguments(p, "the preset to measure (default: seer)", default="seer",
                         overrides_help="config overrides, e.g. model.remat=true")
    p.add_argument("--batch-size", type=int, default=batch_size, help=f"global batch (default {batch_size})")
    p.add_argument("--attention", choices=("xla", "cudnn"), help="attention implementation (model.attention_impl; "
                   "default: the preset's)")
    p.add_argument("--out", help="write the JSON result here")


def _common(p: argparse.ArgumentParser, batch_size: int) -> None:
    _config_args(p, batch_size)
    p.add_argument("--steps", type=int, default=20, help="timed steps (median reported; at least 20)")
    p.add_argument("--warmup", type=int, default=3, help="untimed calls before timing (compilation included)")
    p.add_argument("--allow-few-steps", action="store_true", help="permit fewer than 20 timed steps (smoke tests)")
    p.add_argument("--profile", type=int, default=0, metavar="CALLS",
                   help="after timing, trace CALLS more calls with jax.profiler and add where the device time "
                        "went (kernels, busy time, gaps, by module) to the JSON")


def register(subparsers, name: str, help_text: str) -> None:
    p = subparsers.add_parser(name, help=help_text, description=__doc__)
    sub = p.add_subparsers(dest="bench", metavar="WHAT", required=True)
    t = sub.add_parser("train", help="train-step throughput, memory and MFU")
    _common(t, batch_size=16)
    t.add_argument("--precision", choices=("bf16", "fp32"), help="train.precision (default: the preset's)")
    t.add_argument("--frozen-features", action="store_true",
                   help="feed precomputed MAE features (frozen-feature mode)")
    t.add_argument("--peak-tflops", type=float, help="device peak for MFU (default: known cards)")
    t.set_defaults(func=lazy("seer_jax.bench:run_train"))
    f = sub.add_parser("flops", help="FLOPs of one train step, counted on its HLO lowered for CPU (nothing runs)")
    _config_args(f, batch_size=16)
    f.add_argument("--frozen-features", action="store_true", help="the frozen-feature step (no MAE forward)")
    f.set_defaults(func=lazy("seer_jax.bench:run_flops"))
    i = sub.add_parser("infer", help="policy control-step latency (warm-up >= K steps; model.* overrides apply)")
    _common(i, batch_size=1)
    i.add_argument("--no-cache", action="store_true",
                   help="re-encode the whole K-frame window every step (the reference) instead of caching")
    i.set_defaults(func=lazy("seer_jax.bench:run_infer"))
    try:
        from seer_jax.data_bench import add_parser as add_data_parser
    except ModuleNotFoundError as e:
        sub.add_parser("data", help=f"data pipeline windows/s (unavailable: {e.name} missing)")
    else:
        add_data_parser(sub)
