"""Where a jitted program's device time goes, from the profiler: kernels per call, their summed time, the time
the device was busy, and the gaps between kernels, by kernel and by the Seer module that launched it.

`trace_calls` runs a few calls of a function under `jax.profiler.trace` and reads back the Perfetto trace;
`summarize` turns the trace's events into that summary. On a GPU each kernel, gemm or cuDNN call is one
event on a device stream thread ("Stream #..."); the derived threads the profiler adds beside them ("XLA
Ops", "XLA Modules") repeat the same time and are not counted. A backend whose trace has no device stream
threads (the CPU) gives a summary with no kernels.

The gap figure answers the question the op counts of `seer_jax.bench.device_ops` cannot: whether a step is
bound by what its kernels compute (busy close to the span) or by launching and scheduling them (large gaps).
"""

from __future__ import annotations

import glob
import gzip
import json
import os
import tempfile

import jax

DEVICE_PROCESS = "/device:"
STREAM_THREAD = "Stream"
TOP = 15


def seer_module(op_name: str) -> str | None:
    """The Seer method and submodule an XLA op name comes from: the first level that names a Seer method,
    with any transform around it, and the level under it ("jit(step)/transpose(jvp(Seer.__call__))/
    backbone/..." -> "transpose(jvp(Seer.__call__))/backbone"); None outside the model."""
    levels = op_name.split("/")
    first = next((i for i, level in enumerate(levels) if "Seer." in level), None)
    return None if first is None else "/".join(levels[first:first + 2])


def _module(args: dict, module_of: dict[str, str]) -> str:
    """The module of a kernel event: its `hlo_op` looked up in `module_of`, else any argument that carries
    an op name (the profiler puts the name scope in some versions), else "unattributed"."""
    if args.get("hlo_op") in module_of:
        return module_of[args["hlo_op"]]
    for value in args.values():
        if isinstance(value, str) and (found := seer_module(value)):
            return found
    return "unattributed"


def _intervals_union_us(intervals: list[tuple[float, float]]) -> float:
    """Total length of the union of [start, end) intervals."""
    total, end = 0.0, float("-inf")
    for s, e in sorted(intervals):
        if s > end:
            total += e - s
            end = e
        elif e > end:
            total += e - end
            end = e
    return total


def summarize(events: list[dict], calls: int, module_of: dict[str, str] | None = None) -> dict:
    """Summary per call of the device-stream kernels in Perfetto/Chrome trace `events`.

    `module_of` maps an HLO instruction name (the kernel event's `hlo_op` argument) to the module that
    launched it (`seer_jax.bench.hlo_instructions`); kernels it does not name count as "unattributed".
    Kernels that XLA runs inside a command buffer carry the command buffer's name, not their own: profile
    with `XLA_FLAGS=--xla_gpu_enable_command_buffer=` for a full attribution by module.
    """
    if calls < 1:
        raise ValueError(f"calls must be >= 1, got {calls}")
    processes = {e["pid"]: e["args"]["name"] for e in events
                 if e.get("ph") == "M" and e.get("name") == "process_name"}
    threads = {(e["pid"], e["tid"]): e["args"]["name"] for e in events
               if e.get("ph") == "M" and e.get("name") == "thread_name"}
    on_device = {key: name for key, name in threads.items() if processes.get(key[0], "").startswith(DEVICE_PROCESS)}
    kernels = [e for e in events if e.get("ph") == "X"
               and on_device.get((e["pid"], e.get("tid")), "").startswith(STREAM_THREAD)]
    per = lambda us: round(us / calls / 1e3, 4)  # noqa: E731  µs over all calls -> ms per call
    by_kernel: dict[str, list] = {}
    by_module: dict[str, list] = {}
    for e in kernels:
        for table, key in ((by_kernel, e["name"]), (by_module, _module(e.get("args") or {}, module_of or {}))):
            row = table.setdefault(key, [0, 0.0])
            row[0] += 1
            row[1] += e["dur"]

    def ranked(table, top=None):
        rows = sorted(table.items(), key=lambda kv: -kv[1][1])[:top]
        return [{"name": k, "per_call": round(n / calls, 2), "ms_per_call": per(us)} for k, (n, us) in rows]

    if not kernels:  # the device threads are named, in case a profiler version names its streams otherwise
        return {"calls": calls, "device_threads": sorted(set(on_device.values())), "kernels_per_call": 0, "kernel_ms_per_call": 0.0, "busy_ms_per_call": 0.0,
                "span_ms_per_call": 0.0, "gap_ms_per_call": 0.0, "streams": [], "top_kernels": [], "by_module": []}
    span = max(e["ts"] + e["dur"] for e in kernels) - min(e["ts"] for e in kernels)
    busy = _intervals_union_us([(e["ts"], e["ts"] + e["dur"]) for e in kernels])
    return {
        "calls": calls,
        "kernels_per_call": round(len(kernels) / calls, 2),
        "kernel_ms_per_call": per(sum(e["dur"] for e in kernels)),  # summed; above busy if streams overlap
        "busy_ms_per_call": per(busy),  # some kernel running
        "span_ms_per_call": per(span),  # first kernel's start to last kernel's end, over the calls
        "gap_ms_per_call": per(span - busy),  # no kernel running (includes the host's time between calls)
        "streams": sorted({threads[(e["pid"], e["tid"])] for e in kernels}),
        "top_kernels": ranked(by_kernel, TOP),
        "by_module": ranked(by_module) if module_of else [],
    }


def trace_calls(fn, calls: int, module_of: dict[str, str] | None = None) -> dict:
    """Profile `calls` calls of `fn()` (already compiled and warm; returns something to block on), each
    synchronised, and `summarize` the trace (written to a temporary folder, removed after)."""
    with tempfile.TemporaryDirectory() as root:
        with jax.profiler.trace(root, create_perfetto_trace=True):
            for _ in range(calls):
                jax.block_until_ready(fn())
        found = glob.glob(os.path.join(root, "plugins", "profile", "*", "perfetto_trace.json.gz"))
        if not found:
            raise RuntimeError(f"jax.profiler wrote no perfetto_trace.json.gz under {root}")
        with gzip.open(found[0]) as f:
            trace = json.load(f)
    return summarize(trace["traceEvents"] if isinstance(trace, dict) else trace, calls, module_of)
