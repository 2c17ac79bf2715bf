"""Latency of one policy step at B=1, with and without history caching, direct and through the server.

  python experiments/gpu/policy_latency.py --out experiments/results/policy_latency_h100.json

Random-init weights of the preset (default `seer`: K=10, two 224 px views). Measured, each after warm-up
steps that fill the history and compile:
  jit_*      the pure jitted step on device-resident inputs, timed to `block_until_ready`
             (`seer_jax.bench.bench_infer`, what `seer-jax bench infer` runs)
  direct_*   `Policy.step` from numpy observations to numpy actions (host transfers included)
  server_*   `PolicyClient.infer` round trips to a `PolicyServer` on 127.0.0.1 (msgpack, websocket, policy);
             server_cached serves a `seer-jax export` (the deployed path), server_uncached a Flax policy
  jit_cached_<variant>  the cached jitted step under one of VARIANTS' config overrides (same weights)
`cached` encodes only the newest frame; `uncached` re-encodes the whole window each step (the reference).
Each jit_* section also counts the step's device ops (`seer_jax.bench.device_ops`).
The JSON (device, versions, config, git commit) is rewritten after every section, so a cut-short run
keeps what it measured.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

from seer_jax.bench import bench_infer, observations, step_stats, time_steps
from seer_jax.config import get_preset, override, to_dict
from seer_jax.model.seer import init_params
from seer_jax.policy import Policy
from seer_jax.provenance import environment

PROMPT = "open the drawer"
# Settings that may shorten the B=1 step without changing its weights.
VARIANTS = {"bf16": ["model.compute_dtype=bfloat16"],
            "bf16_cudnn": ["model.compute_dtype=bfloat16", "model.attention_impl=cudnn"]}
SECTIONS = ("jit", "variants", "direct", "server")


def stats(fn, warmup: int, steps: int) -> dict:
    """`seer_jax.bench.step_stats` of `steps` calls of `fn` after `warmup` calls, with the count."""
    return {"n": steps, **step_stats(time_steps(fn, steps, warmup))}


def versions() -> dict:
    """The serving stack's versions (imported only for the server section: the GPU image lacks websockets)."""
    import msgpack
    import websockets

    return {"websockets": websockets.__version__, "msgpack": ".".join(map(str, msgpack.version))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="JSON file to write")
    ap.add_argument("--preset", default="seer")
    ap.add_argument("--steps", type=int, default=300, help="timed steps per measurement")
    ap.add_argument("--server-steps", type=int, default=200, help="timed round trips per server measurement")
    ap.add_argument("--sections", default=",".join(SECTIONS), help=f"comma-separated, of {SECTIONS}")
    ap.add_argument("--budget-s", type=float, default=200.0,
                    help="sections not started by this many seconds are recorded as skipped")
    args = ap.parse_args(argv)
    sections = args.sections.split(",")
    if unknown := set(sections) - set(SECTIONS):
        ap.error(f"unknown sections {sorted(unknown)}; choose from {SECTIONS}")

    t_start = time.perf_counter()
    cfg = get_preset(args.preset)
    m = cfg.model
    warmup = m.seq_len + 5  # fills the history, compiles
    dev = jax.devices()[0]
    report = {"benchmark": "policy_latency", **environment(), "preset": args.preset, "config": to_dict(cfg),
              "batch": 1, "history": m.seq_len, "image_size": m.image_size, "steps": args.steps,
              "server_steps": args.server_steps, "weights": "random init (seed 0)", "results": {},
              "goal": "direct cached p50 <= 3 ms (the PyTorch reference: 29.5 ms on an H200, re-encoding 10 frames)"}
    out_path = Path(args.out)
    out_path.parent.mkdir(parents=True, exist_ok=True)

    def over_budget(section: str) -> bool:
        if time.perf_counter() - t_start <= args.budget_s:
            return False
        save(section, {"skipped": f"over the {args.budget_s:.0f} s budget"})
        return True

    def save(section: str, value) -> None:
        report["results"][section] = value
        report["elapsed_s"] = round(time.perf_counter() - t_start, 1)
        out_path.write_text(json.dumps(report, indent=2))
        print(f"[{report['elapsed_s']:7.1f} s] {section}: {json.dumps(value)}", flush=True)

    params = jax.device_put(init_params(m, jax.random.key(0)), dev)
    jax.block_until_ready(params)
    table = {PROMPT: np.random.default_rng(0).normal(size=m.text_embed_dim).astype(np.float32)}
    s = m.image_size
    frames = [{**obs, "instruction": [PROMPT]} for obs in observations(m, 1)]
    save("setup", {"init_s": round(time.perf_counter() - t_start, 1)})

    # the pure jitted step on device-resident inputs (seer_jax.bench: `seer-jax bench infer`)
    jit_runs = {f"jit_{'cached' if c else 'uncached'}": (cfg, c) for c in (True, False) if "jit" in sections}
    if "variants" in sections:
        jit_runs.update({f"jit_cached_{v}": (override(cfg, o), True) for v, o in VARIANTS.items()})
    for name, (run_cfg, cached) in jit_runs.items():
        if over_budget(name):
            continue
        r = bench_infer(run_cfg, 1, args.steps, warmup, cache_history=cached, params=params)
        save(name, {k: r[k] for k in ("steps_timed", "warmup", "compile_s", "step_ms_median", "step_ms_p10",
                                      "step_ms_p50", "step_ms_p90", "step_ms_p99", "steps_per_s",
                                      "peak_memory_bytes", "flops_per_step", "device_ops")}
             | {"overrides": VARIANTS.get(name.removeprefix("jit_cached_"), [])})

    # the Policy API from numpy to numpy
    for cached in (True, False) if "direct" in sections else ():
        if over_budget(f"direct_{'cached' if cached else 'uncached'}"):
            continue
        policy = Policy.from_params(params, cfg, num_worlds=1, cache_history=cached, tokenizer=None,
                                    instruction_features=table, temporal_ensembling=False,
                                    image_shapes={"rgb_static": (s, s), "rgb_gripper": (s, s)})
        counter = iter(range(10 ** 9))
        save(f"direct_{'cached' if cached else 'uncached'}",
             stats(lambda: policy.step(frames[next(counter) % len(frames)]), warmup, args.steps))
    c, u = report["results"].get("direct_cached", {}), report["results"].get("direct_uncached", {})
    if "step_ms_p50" in c and "step_ms_p50" in u:
        save("direct_speedup_p50", round(u["step_ms_p50"] / c["step_ms_p50"], 2))

    if "server" in sections and not over_budget("server_cached"):
        from seer_jax.export.reader import load_export
        from seer_jax.export.writer import export_policy
        from seer_jax.serve.client import PolicyClient
        from seer_jax.serve.server import PolicyServer

        report["serving_versions"] = versions()
        wire_frames = [{"rgb_static": f["rgb_static"][0], "rgb_gripper": f["rgb_gripper"][0],
                        "state": f["state"][0], "prompt": PROMPT} for f in frames]
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            export = load_export(export_policy(params, cfg, Path(tmp) / "export", instruction_features=table,
                                               temporal_ensembling=False), tokenizer=None)
            export_s = time.perf_counter() - t0
            sources = {"server_cached": lambda: export.policy(1),
                       "server_uncached": lambda: Policy.from_params(
                           params, cfg, num_worlds=1, cache_history=False, tokenizer=None,
                           instruction_features=table, temporal_ensembling=False,
                           image_shapes={"rgb_static": (s, s), "rgb_gripper": (s, s)})}
            for name, make in sources.items():
                if over_budget(name):
                    continue
                server = PolicyServer(make, "127.0.0.1", 0).start()
                try:
                    with PolicyClient("127.0.0.1", server.port) as client:
                        counter, infer_ms = iter(range(10 ** 9)), []

                        def round_trip():
                            reply = client.infer(wire_frames[next(counter) % len(wire_frames)])
                            infer_ms.append(reply["server_timing"]["infer_ms"])

                        result = {"round_trip": stats(round_trip, warmup, args.server_steps),
                                  "server_infer": {"n": args.server_steps,
                                                   **step_stats([t / 1e3 for t in infer_ms[warmup:]])}}
                        if name == "server_cached":
                            result["export_and_load_s"] = round(export_s, 1)
                        save(name, result)
                finally:
                    server.stop()
    report["total_s"] = round(time.perf_counter() - t_start, 1)
    out_path.write_text(json.dumps(report, indent=2))
    print(f"wrote {out_path} in {report['total_s']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
