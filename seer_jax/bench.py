"""The measurements of `seer-jax bench train | infer | flops` (its parsers and the description of what each
measures: `seer_jax.bench_cli`), written as JSON with device, versions, config and git commit."""

from __future__ import annotations

import json
import os
import re
import statistics
import time
from dataclasses import replace
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from seer_jax.cli import preset_config
from seer_jax.config import Config, to_dict
from seer_jax.device_profile import seer_module, trace_calls
from seer_jax.provenance import environment

# The bf16 dense-matmul peak (TFLOP/s) that MFU divides by, per card; pass --peak-tflops to use another.
PEAK_TFLOPS = {"H100": 790.0, "H200": 790.0}


def peak_memory_bytes() -> int | None:
    stats = [d.memory_stats() or {} for d in jax.local_devices()]
    peaks = [s.get("peak_bytes_in_use") for s in stats if s.get("peak_bytes_in_use") is not None]
    return max(peaks) if peaks else None


def peak_tflops(device_kind: str, given: float | None) -> float | None:
    if given:
        return given
    return next((v for k, v in PEAK_TFLOPS.items() if k in device_kind), None)


def time_steps(fn, steps: int, warmup: int) -> list[float]:
    """Seconds per call of `fn()` (which returns something to block on), after `warmup` calls."""
    for _ in range(warmup):
        jax.block_until_ready(fn())
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return times


def step_stats(times: list[float], percentiles=(10, 50, 90, 99)) -> dict:
    """{"step_ms_median", "step_ms_p<q>" ...} of per-step seconds."""
    out = {"step_ms_median": statistics.median(times) * 1e3}
    out.update({f"step_ms_p{q}": float(np.percentile(times, q)) * 1e3 for q in percentiles})
    return out


def counted_flops(lowered) -> float | None:
    """FLOPs of one step counted on the lowered HLO (backend-independent: GPU executables hide cuBLAS and
    cuDNN calls from their own cost analysis)."""
    try:
        cost = lowered.cost_analysis()
    except Exception:  # noqa: BLE001 - not every backend reports costs
        return None
    if isinstance(cost, (list, tuple)):
        cost = cost[0] if cost else {}
    flops = (cost or {}).get("flops")
    return float(flops) if flops else None


# Entry-computation instructions that launch nothing: they name, alias or group buffers.
_NO_LAUNCH = {"parameter", "constant", "get-tuple-element", "tuple", "bitcast", "after-all", "opt-barrier"}


def hlo_instructions(compiled, entry_only: bool = True) -> list[tuple[str, str, str]]:
    """(name, opcode, module) of each instruction of a compiled program's entry computation (or, with
    `entry_only` False, of every computation: the kernels of loop bodies and fusions too). Entry
    instructions whose opcode is not in `_NO_LAUNCH` launch work (on a GPU: one kernel, gemm or cuDNN call
    each, unless a command buffer groups them). The module is the Seer method and submodule the op came
    from (`seer_jax.device_profile.seer_module` of its op name, e.g. "Seer.predict_newest/backbone",
    "transpose(jvp(Seer.__call__))/backbone" for a backward pass); "other" outside the model. Read from the optimised HLO text, so it is exact for the
    program that runs, and needs no profiler."""
    text = compiled.as_text()
    if entry_only:
        start = text.index("\nENTRY ")
        text = text[start:text.index("\n}", start)]
    out = []
    for line in text.splitlines():
        m = re.search(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*\S.*?\s([a-z][a-z0-9-]*)\(", line)
        if not m:
            continue
        name = re.search(r'op_name="([^"]*)"', line)
        out.append((m.group(1), m.group(2), (seer_module(name.group(1)) if name else None) or "other"))
    return out


def device_ops(compiled) -> dict:
    """How many instructions of `compiled`'s entry computation launch work, by opcode and by module
    (`hlo_instructions`)."""
    ops: dict[str, int] = {}
    modules: dict[str, int] = {}
    for _, op, module in hlo_instructions(compiled):
        ops[op] = ops.get(op, 0) + 1
        if op not in _NO_LAUNCH:
            modules[module] = modules.get(module, 0) + 1
    by_count = lambda d: dict(sorted(d.items(), key=lambda kv: -kv[1]))  # noqa: E731
    return {"launching": sum(modules.values()), "by_opcode": by_count(ops), "launching_by_module": by_count(modules)}


def profile(compiled, fn, calls: int) -> dict:
    """`seer_jax.device_profile.trace_calls` of `calls` calls of `fn`, kernels attributed to the modules of
    `compiled` (the program `fn` runs). A profiler failure is recorded, not raised: the timings it follows
    are kept."""
    try:
        return trace_calls(fn, calls, {name: module for name, _, module in hlo_instructions(compiled, False)})
    except Exception as e:  # noqa: BLE001 - the profiler's plugins differ between backends and versions
        return {"calls": calls, "error": f"{type(e).__name__}: {e}"}


def random_batch(cfg: Config, batch_size: int, frozen_features: bool, sharding) -> dict:
    """A train-step batch (accum 1) of random data, placed on the devices: pixels (of clips of
    data.windows_per_clip windows where that is > 1), or (frozen features) what a feature store gives: float16
    MAE features of the K frames and the foresight frames, no pixels."""
    from seer_contract.batch import CLIP_FRAMES, FEATURES, FORESIGHT, FRAMES, window_needed

    m = cfg.model
    window = max(cfg.data.window, window_needed(m.seq_len, m.supervised_steps, cfg.data.future_steps))
    kp, a = m.supervised_steps, m.action_pred_steps
    key = jax.random.key(0)
    ks = jax.random.split(key, 6)
    b = (1, batch_size)

    g = cfg.data.windows_per_clip
    if g > 1 and (frozen_features or batch_size % g):
        raise ValueError(f"data.windows_per_clip={g} takes pixel batches of whole clips; batch {batch_size}"
                         f"{', frozen features' if frozen_features else ''}")
    key_, lead = ((FORESIGHT, (*b, kp)) if frozen_features else (FRAMES, (*b, window)) if g == 1
                  else (CLIP_FRAMES, (1, batch_size // g, g + window - 1)))

    def make():
        batch = {
            key_: jax.random.randint(
                ks[0], (*lead, 2, m.image_size, m.image_size, 3), 0, 256, jnp.int32).astype(jnp.uint8),
            "frame_mask": jnp.ones((*b, window), bool),
            "state": jax.random.normal(ks[1], (*b, window, m.state_dim)),
            "actions": jnp.concatenate([jax.random.uniform(ks[2], (*b, kp, a, 6), minval=-1, maxval=1),
                                        jax.random.bernoulli(ks[3], 0.5, (*b, kp, a, 1)).astype(jnp.float32)], -1),
            "action_mask": jnp.ones((*b, kp, a), bool),
            "text_tokens": jnp.zeros((*b, m.text_context), jnp.int32).at[..., 0].set(49406).at[..., 1].set(49407),
        }
        if frozen_features:
            batch[FEATURES] = jax.random.normal(
                ks[4], (*b, m.seq_len, 2, 1 + m.num_patches, m.vit_width), jnp.float16)
        return batch

    return jax.jit(make, out_shardings=sharding)()


def bench_train(cfg: Config, batch_size: int, steps: int, warmup: int, frozen_features: bool,
                peak: float | None, profile_calls: int = 0) -> dict:
    from seer_jax import parallel
    from seer_jax.train.optimizer import make_optimizer
    from seer_jax.train.state import abstract_state, init_state, state_shardings
    from seer_jax.train.step import batch_shardings, make_train_step

    cfg = replace(cfg, train=replace(cfg.train, batch_size=batch_size, grad_accum=1))
    mesh = parallel.mesh_from_config(cfg.train)
    optimizer = make_optimizer(cfg.train)
    shardings = state_shardings(abstract_state(cfg, optimizer), mesh)
    state = init_state(cfg, optimizer, shardings)
    batch = random_batch(cfg, batch_size, frozen_features, batch_shardings(mesh))
    step = make_train_step(cfg, mesh, optimizer, shardings)
    t0 = time.perf_counter()
    lowered = step.lower(state, batch)
    compiled = lowered.compile()
    compile_s = time.perf_counter() - t0
    flops = counted_flops(lowered)
    flops_counted_on = jax.default_backend()
    if flops is None:  # the GPU backend's cost analysis reports nothing: count the same step lowered for CPU
        flops, flops_counted_on = counted_flops(lower_train_step_for_cpu(cfg, batch_size, frozen_features)), "cpu"
    holder = {"state": state}

    def run():
        holder["state"], metrics = compiled(holder["state"], batch)
        return metrics["total"]

    times = time_steps(run, steps, warmup)
    med = statistics.median(times)
    env = environment()
    peak = peak_tflops(env["device"], peak)
    achieved = flops / med / 1e12 if flops else None
    return {
        "kind": "train", **env,
        "config": {"preset": cfg.name, "batch_size": batch_size, "precision": cfg.train.precision,
                   "attention_impl": cfg.model.attention_impl, "frozen_features": frozen_features,
                   "windows_per_clip": cfg.data.windows_per_clip,
                   "mesh": dict(mesh.shape), "full": to_dict(cfg)},
        "steps_timed": steps, "warmup": warmup, "compile_s": compile_s,
        **step_stats(times, (10, 90)),
        "samples_per_s": batch_size / med,
        "peak_memory_bytes": peak_memory_bytes(),
        "flops_per_step": flops, "flops_counted_on": flops_counted_on, "achieved_tflops": achieved,
        "peak_tflops": peak, "mfu": achieved / peak if achieved and peak else None,
        **({"profile": profile(compiled, run, profile_calls)} if profile_calls else {}),
    }


def lower_train_step_for_cpu(cfg: Config, batch_size: int, frozen_features: bool):
    """The train step of `bench_train` lowered (not compiled) for one CPU device, on abstract inputs; with
    XLA attention, the same arithmetic as cuDNN's kernel (which does not lower for CPU)."""
    from seer_jax import parallel
    from seer_jax.train.optimizer import make_optimizer
    from seer_jax.train.state import abstract_state, state_shardings
    from seer_jax.train.step import batch_shardings, make_train_step

    cfg = replace(cfg, model=replace(cfg.model, attention_impl="xla"),
                  train=replace(cfg.train, batch_size=batch_size, grad_accum=1, mesh_data=1, mesh_fsdp=1))
    mesh = parallel.mesh_from_config(cfg.train, jax.devices("cpu")[:1])
    optimizer = make_optimizer(cfg.train)
    abstract = abstract_state(cfg, optimizer)
    shardings = state_shardings(abstract, mesh)
    batch_sharding = batch_shardings(mesh)
    with jax.default_device(jax.devices("cpu")[0]):
        batch = jax.eval_shape(lambda: random_batch(cfg, batch_size, frozen_features, batch_sharding))
    as_input = lambda x, sh: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sh)  # noqa: E731
    state = jax.tree.map(as_input, abstract, shardings)
    batch = jax.tree.map(lambda x: as_input(x, batch_sharding), batch)
    return make_train_step(cfg, mesh, optimizer, shardings).lower(state, batch)


def observations(m, num_worlds: int, count: int = 16, seed: int = 0) -> list[dict]:
    """`count` random observations of `num_worlds` worlds for ModelConfig `m` (numpy): rgb_static and
    rgb_gripper (N, S, S, 3) uint8, state (N, state_dim) float32. Steps cycle through them."""
    rng = np.random.default_rng(seed)
    s = m.image_size
    return [{"rgb_static": rng.integers(0, 256, (num_worlds, s, s, 3), dtype=np.uint8),
             "rgb_gripper": rng.integers(0, 256, (num_worlds, s, s, 3), dtype=np.uint8),
             "state": rng.normal(size=(num_worlds, m.state_dim)).astype(np.float32)} for _ in range(count)]


def bench_infer(cfg: Config, batch_size: int, steps: int, warmup: int, cache_history: bool = True,
                params=None, profile_calls: int = 0) -> dict:
    """Time `seer_jax.policy.jitted_step` (one control step of `batch_size` worlds) on device-resident inputs.

    Random-init weights (seed 0) unless `params` are given; random text features; the execution mode of
    `cfg.eval`. The warm-up is at least K steps, so timed steps run with a full history.
    """
    from seer_jax.model.seer import init_params
    from seer_jax.policy import init_cache, jitted_step, norm_arrays

    m, dev = cfg.model, jax.devices()[0]
    warmup = max(warmup, m.seq_len)
    weights = "random init (seed 0)" if params is None else "given"
    params = jax.device_put(init_params(m, jax.random.key(0)) if params is None else params, dev)
    norm = jax.device_put(norm_arrays(None), dev)
    text = np.random.default_rng(1).normal(size=(batch_size, m.text_embed_dim)).astype(np.float32)
    inputs = [jax.device_put({**obs, "text": text, "reset": np.zeros(batch_size, bool)}, dev)
              for obs in observations(m, batch_size)]
    step = jitted_step(m, cache_history, cfg.eval.temporal_ensembling, cfg.eval.ensembling_temp)
    holder = {"cache": jax.device_put(init_cache(m, batch_size, cache_history), dev), "i": 0}
    t0 = time.perf_counter()
    lowered = step.lower(params, norm, holder["cache"], inputs[0])
    compiled = lowered.compile()
    compile_s = time.perf_counter() - t0

    def run():
        out, holder["cache"] = compiled(params, norm, holder["cache"], inputs[holder["i"] % len(inputs)])
        holder["i"] += 1
        return out["actions"]

    times = time_steps(run, steps, warmup)
    return {
        "kind": "infer", **environment(),
        "config": {"preset": cfg.name, "batch_size": batch_size, "cache_history": cache_history,
                   "temporal_ensembling": cfg.eval.temporal_ensembling, "compute_dtype": m.compute_dtype,
                   "vision_dtype": m.vision_dtype, "attention_impl": m.attention_impl, "history": m.seq_len,
                   "image_size": m.image_size, "weights": weights,
                   "full": to_dict(cfg)},
        "steps_timed": steps, "warmup": warmup, "compile_s": compile_s,
        **step_stats(times), "steps_per_s": 1.0 / statistics.median(times),
        "peak_memory_bytes": peak_memory_bytes(), "flops_per_step": counted_flops(lowered),
        "device_ops": device_ops(compiled),
        **({"profile": profile(compiled, run, profile_calls)} if profile_calls else {}),
    }


def _resolve(args) -> Config:
    cfg = preset_config(args.preset, args.overrides, f"bench {args.bench}")
    if getattr(args, "precision", None):
        cfg = replace(cfg, train=replace(cfg.train, precision=args.precision))
    if args.attention:
        cfg = replace(cfg, model=replace(cfg.model, attention_impl=args.attention))
    return cfg


def _write(result: dict, out: str | None) -> None:
    text = json.dumps(result, indent=2, default=str)
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(text)
    summary = {k: result[k] for k in ("device", "samples_per_s", "steps_per_s", "step_ms_median", "step_ms_p99",
                                      "peak_memory_bytes", "mfu", "flops_per_sample") if k in result}
    print(json.dumps(summary, default=str))


def _check_steps(args) -> None:
    if args.steps < 20 and not args.allow_few_steps:
        raise SystemExit(f"seer-jax bench {args.bench}: time at least 20 steps (--steps), or pass --allow-few-steps")
    if args.profile < 0:
        raise SystemExit(f"seer-jax bench {args.bench}: --profile takes a number of calls >= 0, got {args.profile}")


def run_train(args) -> int:
    cfg = _resolve(args)
    _check_steps(args)
    _write(bench_train(cfg, args.batch_size, args.steps, args.warmup, args.frozen_features, args.peak_tflops,
                       args.profile), args.out)
    return 0


def run_infer(args) -> int:
    cfg = _resolve(args)
    _check_steps(args)
    _write(bench_infer(cfg, args.batch_size, args.steps, args.warmup, cache_history=not args.no_cache,
                       profile_calls=args.profile), args.out)
    return 0


def run_flops(args) -> int:
    cfg = _resolve(args)
    flops = counted_flops(lower_train_step_for_cpu(cfg, args.batch_size, args.frozen_features))
    _write({"kind": "train_flops", **environment(), "flops_counted_on": "cpu",
            "config": {"preset": cfg.name, "batch_size": args.batch_size, "precision": cfg.train.precision,
                       "frozen_features": args.frozen_features, "full": to_dict(cfg)},
            "flops_per_step": flops, "flops_per_sample": flops / args.batch_size}, args.out)
    return 0
