"""The profile summary on a hand-made trace, and the HLO names that attribute kernels to Seer modules."""

import jax
import jax.numpy as jnp
import pytest

from seer_jax.bench import hlo_instructions
from seer_jax.device_profile import seer_module, summarize, trace_calls


def _trace():
    meta = lambda pid, tid, kind, name: {"ph": "M", "pid": pid, "tid": tid, "name": kind,  # noqa: E731
                                        "args": {"name": name}}
    kernel = lambda tid, ts, dur, name, op: {"ph": "X", "pid": 1, "tid": tid, "ts": ts, "dur": dur,  # noqa: E731
                                             "name": name, "args": {"hlo_op": op}}
    return [
        meta(1, None, "process_name", "/device:GPU:0"), meta(2, None, "process_name", "/host:CPU"),
        meta(1, 10, "thread_name", "Stream #7(Compute)"), meta(1, 11, "thread_name", "XLA Ops"),
        meta(2, 20, "thread_name", "python"),
        kernel(10, 0.0, 10.0, "gemm", "fusion.1"),
        kernel(10, 5.0, 10.0, "loop_add", "fusion.2"),  # overlaps the first: busy counts it once
        kernel(10, 30.0, 5.0, "gemm", "custom-call.3"),
        kernel(11, 0.0, 100.0, "fusion.1", "fusion.1"),  # a derived line: repeats the stream's time
        {"ph": "X", "pid": 2, "tid": 20, "ts": 0.0, "dur": 500.0, "name": "PjitFunction(step)"},  # the host
    ]


def test_summary_counts_stream_kernels_busy_time_and_gaps():
    s = summarize(_trace(), calls=1, module_of={"fusion.1": "Seer.a/backbone", "fusion.2": "Seer.a/backbone"})
    assert s["kernels_per_call"] == 3
    assert s["kernel_ms_per_call"] == pytest.approx(0.025)
    assert s["busy_ms_per_call"] == pytest.approx(0.020)  # [0, 15) and [30, 35)
    assert s["span_ms_per_call"] == pytest.approx(0.035)
    assert s["gap_ms_per_call"] == pytest.approx(0.015)
    assert s["streams"] == ["Stream #7(Compute)"]
    assert s["top_kernels"][0] == {"name": "gemm", "per_call": 2, "ms_per_call": pytest.approx(0.015)}
    assert s["by_module"] == [{"name": "Seer.a/backbone", "per_call": 2, "ms_per_call": pytest.approx(0.020)},
                              {"name": "unattributed", "per_call": 1, "ms_per_call": pytest.approx(0.005)}]


def test_kernels_named_by_scope_but_not_by_hlo_op_still_find_their_module():
    events = _trace()[:5] + [{"ph": "X", "pid": 1, "tid": 10, "ts": 0.0, "dur": 4.0, "name": "k",
                              "args": {"hlo_op": "command_buffer.1",
                                       "name": "jit(step)/transpose(jvp(Seer.__call__))/backbone/dot"}},
                             {"ph": "X", "pid": 1, "tid": 10, "ts": 5.0, "dur": 1.0, "name": "k2", "args": {}}]
    s = summarize(events, 1, module_of={"fusion.1": "Seer.a/backbone"})
    assert {r["name"]: r["per_call"] for r in s["by_module"]} == {
        "transpose(jvp(Seer.__call__))/backbone": 1, "unattributed": 1}
    assert seer_module("jit(f)/Seer.predict_newest/backbone/block_0") == "Seer.predict_newest/backbone"
    assert seer_module("jit(f)/optax/adam") is None


def test_summary_is_per_call_and_rejects_no_calls():
    one, two = summarize(_trace(), 1), summarize(_trace(), 2)
    assert two["kernels_per_call"] == one["kernels_per_call"] / 2
    assert two["busy_ms_per_call"] == pytest.approx(one["busy_ms_per_call"] / 2)
    assert one["by_module"] == []  # no attribution asked for
    with pytest.raises(ValueError, match="calls"):
        summarize(_trace(), 0)


def test_a_trace_without_device_streams_has_no_kernels():
    s = summarize([e for e in _trace() if e.get("pid") != 1], calls=3)
    assert s["kernels_per_call"] == 0 and s["top_kernels"] == [] and s["device_threads"] == []
    unnamed = [e for e in _trace() if e.get("args", {}).get("name") != "Stream #7(Compute)"]
    assert summarize(unnamed, 1)["device_threads"] == ["XLA Ops"]  # says what the device's threads are called


def test_hlo_names_attribute_forward_and_backward_to_the_seer_module():
    def loss(w, x):
        with jax.named_scope("Seer.__call__"), jax.named_scope("backbone"):
            return jnp.sum(jnp.tanh(x @ w))

    x = jnp.ones((16, 16))
    compiled = jax.jit(jax.grad(loss)).lower(x, x).compile()
    every, entry = hlo_instructions(compiled, entry_only=False), hlo_instructions(compiled)
    assert {n for n, _, _ in entry} <= {n for n, _, _ in every}  # entry names are among all names
    assert len(every) > len(entry)  # fusions' bodies too
    modules = {m for _, _, m in every}
    assert "jvp(Seer.__call__)/backbone" in modules  # the forward pass under differentiation
    assert "transpose(jvp(Seer.__call__))/backbone" in modules  # its backward pass


def test_trace_calls_runs_the_function_under_the_profiler():
    f = jax.jit(lambda x: jnp.sin(x) * 2)
    x = jnp.ones(8)
    calls = []
    s = trace_calls(lambda: calls.append(1) or f(x), 4)
    assert len(calls) == 4 and s["calls"] == 4
    if jax.default_backend() == "cpu":  # no device stream threads on the CPU
        assert s["kernels_per_call"] == 0
