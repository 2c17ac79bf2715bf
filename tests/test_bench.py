"""`seer-jax bench infer`: the policy control step timed, cached and uncached, written as JSON."""

import json

import pytest

from seer_jax.cli import main


def _infer(tmp_path, *extra):
    out = tmp_path / f"infer{''.join(extra)}.json"
    assert main(["bench", "infer", "--preset", "tiny", "--allow-few-steps", "--steps", "2", "--out", str(out),
                 *extra]) == 0
    return json.loads(out.read_text())


def test_bench_infer_cached_and_uncached(tmp_path):
    results = {True: _infer(tmp_path), False: _infer(tmp_path, "--no-cache")}
    for cache, r in results.items():
        assert r["kind"] == "infer" and r["device"] and r["commit"] and r["jax"]
        assert r["config"]["preset"] == "tiny" and r["config"]["batch_size"] == 1
        assert r["config"]["cache_history"] is cache
        assert r["steps_timed"] == 2 and r["warmup"] >= r["config"]["history"]  # timed with a full history
        assert 0 < r["step_ms_p10"] <= r["step_ms_p50"] <= r["step_ms_p90"] <= r["step_ms_p99"]
        assert r["step_ms_median"] == r["step_ms_p50"]
        assert r["steps_per_s"] == pytest.approx(1e3 / r["step_ms_median"])
        assert r["compile_s"] > 0 and "peak_memory_bytes" in r and r["flops_per_step"] > 0
    # counted on the HLO: the cached step encodes one frame, the uncached one all K = 4
    assert results[False]["flops_per_step"] > 2 * results[True]["flops_per_step"]


def test_bench_infer_needs_20_steps_unless_allowed(tmp_path):
    with pytest.raises(SystemExit, match="at least 20 steps"):
        main(["bench", "infer", "--preset", "tiny", "--steps", "2", "--out", str(tmp_path / "x.json")])
