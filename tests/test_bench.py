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
    results = {True: _infer(tmp_path, "--profile", "2"), False: _infer(tmp_path, "--no-cache")}
    for cache, r in results.items():
        assert r["kind"] == "infer" and r["device"] and r["commit"] and r["jax"]
        assert r["config"]["preset"] == "tiny" and r["config"]["batch_size"] == 1
        assert r["config"]["cache_history"] is cache
        assert r["steps_timed"] == 2 and r["warmup"] >= r["config"]["history"]  # timed with a full history
        assert 0 < r["step_ms_p10"] <= r["step_ms_p50"] <= r["step_ms_p90"] <= r["step_ms_p99"]
        assert r["step_ms_median"] == r["step_ms_p50"]
        assert r["steps_per_s"] == pytest.approx(1e3 / r["step_ms_median"])
        assert r["compile_s"] > 0 and "peak_memory_bytes" in r and r["flops_per_step"] > 0
        ops = r["device_ops"]
        assert ops["launching"] == sum(n for op, n in ops["by_opcode"].items()
                                       if op not in ("parameter", "constant", "get-tuple-element", "tuple",
                                                     "bitcast", "after-all", "opt-barrier"))
        assert ops["by_opcode"]["parameter"] > 0 and ops["launching"] > 0
        assert sum(ops["launching_by_module"].values()) == ops["launching"]
        assert ops["launching_by_module"]["Seer.predict_newest/backbone"] > 0
    # the profiler ran after the timing (on the CPU its trace has no device kernels to count)
    prof = results[True]["profile"]
    assert prof["calls"] == 2 and "error" not in prof and "profile" not in results[False]
    # counted on the HLO: the cached step encodes one frame, the uncached one all K = 4
    assert results[False]["flops_per_step"] > 2 * results[True]["flops_per_step"]


def test_device_ops_count_the_launching_instructions():
    import jax
    import jax.numpy as jnp

    from seer_jax.bench import device_ops

    def chain(n):
        def f(a, b):
            for _ in range(n):
                a = jnp.tanh(a @ b)
            return a
        x = jnp.ones((32, 32))
        return device_ops(jax.jit(f).lower(x, x).compile())

    two, four = chain(2), chain(4)
    assert two["by_opcode"]["parameter"] == 2  # two inputs, launching nothing
    assert two["launching"] >= 2  # each matmul + tanh launches at least one op
    assert four["launching"] == 2 * two["launching"]  # and each layer the same number


def test_bench_infer_needs_20_steps_unless_allowed(tmp_path):
    with pytest.raises(SystemExit, match="at least 20 steps"):
        main(["bench", "infer", "--preset", "tiny", "--steps", "2", "--out", str(tmp_path / "x.json")])
    with pytest.raises(SystemExit, match="--profile takes"):
        main(["bench", "infer", "--preset", "tiny", "--profile", "-1", "--out", str(tmp_path / "x.json")])


def test_train_flops_counted_on_cpu_scale_with_batch_and_drop_without_pixels():
    """The FLOP count bench train falls back to on GPU (whose cost analysis reports none): the same step
    lowered for CPU. Twice the batch is twice the FLOPs; frozen features skip the MAE forward."""
    from seer_jax.bench import counted_flops, lower_train_step_for_cpu
    from seer_jax.config import get_preset

    cfg = get_preset("tiny")
    one, two = (counted_flops(lower_train_step_for_cpu(cfg, b, False)) for b in (1, 2))
    frozen = counted_flops(lower_train_step_for_cpu(cfg, 2, True))
    assert 1.9 < two / one < 2.05, (one, two)  # the optimizer update does not scale with the batch
    assert frozen < 0.9 * two


def test_train_step_on_clips_encodes_fewer_frames():
    """`bench train data.windows_per_clip=G` times the clip layout: its step (lowered for CPU, as the FLOP
    count of bench train) runs the MAE on fewer frames than the same batch of separate windows."""
    from seer_jax.bench import counted_flops, lower_train_step_for_cpu
    from seer_jax.config import get_preset, override

    cfg = override(get_preset("tiny"), ["model.vit_depth=4"])  # the MAE a larger share, as in `seer`
    windows, clips = (counted_flops(lower_train_step_for_cpu(override(cfg, [f"data.windows_per_clip={g}"]), 8, False))
                      for g in (1, 4))
    assert clips < 0.9 * windows, (windows, clips)


def test_train_breakdown_script_times_every_part(tmp_path):
    """experiments/gpu/train_breakdown.py (run on the GPU machine) on the tiny preset: every part timed,
    FLOPs counted for the model parts."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parents[1] / "experiments" / "gpu"))
    import train_breakdown

    out = tmp_path / "bd.json"
    assert train_breakdown.main(["--out", str(out), "--preset", "tiny", "--batch-size", "2", "--steps", "1",
                                 "--warmup", "1"]) == 0
    parts = json.loads(out.read_text())["parts"]
    assert list(parts) == ["mae_forward", "text_forward", "resampler_fwd_bwd", "backbone_fwd_bwd",
                           "foresight_decoder_fwd_bwd", "adamw_update"]
    assert all(p["step_ms_median"] > 0 and p["temp_bytes"] >= 0 for p in parts.values())
    assert all(parts[k]["flops"] > 0 for k in list(parts)[:-1])


def test_optimizer_update_script_agrees_across_variants(tmp_path):
    """experiments/gpu/optimizer_update.py on the tiny preset: the three update variants timed and profiled,
    the flat one launching fewer ops, all three giving the same parameters after one update."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parents[1] / "experiments" / "gpu"))
    import optimizer_update

    out = tmp_path / "opt.json"
    assert optimizer_update.main(["--out", str(out), "--preset", "tiny", "--steps", "2", "--warmup", "1",
                                  "--profile", "1"]) == 0
    r = json.loads(out.read_text())
    v = r["variants"]
    assert list(v) == ["configured", "no_clip", "flattened"] and r["tensors"] > 10 and r["parameters"] > 0
    assert all(x["step_ms_median"] > 0 and x["profile"]["calls"] == 1 for x in v.values())
    assert v["flattened"]["launching_ops"] < v["no_clip"]["launching_ops"] < v["configured"]["launching_ops"]
    assert v["configured"]["max_abs_diff_vs_configured"] == 0
    assert max(x["max_abs_diff_vs_configured"] for x in v.values()) < 1e-5


def test_bench_flops_cli(tmp_path, capsys):
    out = tmp_path / "flops.json"
    assert main(["bench", "flops", "--preset", "tiny", "--batch-size", "2", "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["flops_per_step"] == 2 * r["flops_per_sample"] > 0 and r["config"]["batch_size"] == 2
    # a cuDNN-attention config is counted through XLA attention (cuDNN does not lower for CPU): same count
    assert main(["bench", "flops", "--preset", "tiny", "--batch-size", "2", "--attention", "cudnn",
                 "--out", str(out)]) == 0
    assert json.loads(out.read_text())["flops_per_step"] == r["flops_per_step"]


def test_environment_takes_the_commit_passed_in(monkeypatch):
    """A copy made elsewhere (the GPU machine's) may hold a stale .git: SEER_JAX_COMMIT wins over it."""
    from seer_jax.provenance import environment

    monkeypatch.setenv("SEER_JAX_COMMIT", "0123abc")
    env = environment()
    assert (env["commit"], env["dirty"]) == ("0123abc", False)
    monkeypatch.delenv("SEER_JAX_COMMIT")
    assert environment()["commit"] != "0123abc"


def test_crop_bandwidth_script_copies_the_crops_and_reports_both_worker_kinds(tmp_path):
    """experiments/gpu/crop_bandwidth.py: its copy writes exactly the random-shift crops, and a run (in its
    own process: it forks workers) reports threads and processes for both destinations."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    import numpy as np

    gpu = Path(__file__).parents[1] / "experiments" / "gpu"
    sys.path.insert(0, str(gpu))
    import crop_bandwidth as cb

    pool = np.random.default_rng(0).integers(0, 256, (5, cb.S + 2 * cb.PAD, cb.S + 2 * cb.PAD, 3), np.uint8)
    dst = np.zeros((3, 2, 2, cb.S, cb.S, 3), np.uint8)
    cb.crops(dst, pool, range(3), 2, seed=7)
    rng = np.random.default_rng(7)  # the same draws, in the same order, as crops()
    frames, offs = rng.integers(0, 5, (3, 2, 2)), rng.integers(0, 2 * cb.PAD + 1, (3, 2, 2, 2))
    for w in range(3):
        for i in range(2):
            for v in range(2):
                oy, ox = offs[w, i, v]
                assert np.array_equal(dst[w, i, v], pool[frames[w, i, v], oy:oy + cb.S, ox:ox + cb.S])

    out = tmp_path / "cb.json"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])}
    subprocess.run([sys.executable, str(gpu / "crop_bandwidth.py"), "--out", str(out), "--batch", "4",
                    "--pool-frames", "8", "--passes", "1", "--workers", "1,2"], check=True, env=env, timeout=300)
    report = json.loads(out.read_text())
    assert report["commit"] and report["config"]["batch"] == 4
    for dest in ("cache", "batch"):
        runs = report["results"][dest]
        assert [(r["mode"], r["workers"]) for r in runs] == [("threads", 1), ("threads", 2),
                                                             ("processes", 1), ("processes", 2)]
        for r in runs:
            window_bytes = 13 * 2 * cb.S * cb.S * 3
            assert r["gb_per_s_written"] == pytest.approx(r["windows_per_s"] * window_bytes / 1e9, rel=0.02)


def test_mae_attention_script_times_xla_and_records_cudnn_where_missing(tmp_path):
    import sys
    from pathlib import Path

    import jax

    sys.path.insert(0, str(Path(__file__).parents[1] / "experiments" / "gpu"))
    import mae_attention

    out = tmp_path / "mae.json"
    assert mae_attention.main([str(out), "--frames", "2", "--image-size", "32", "--steps", "1"]) == 0
    report = json.loads(out.read_text())
    assert report["config"]["tokens"] == 5 and report["commit"]
    runs = report["runs"]
    assert runs["xla"]["ms_median"] > 0 and runs["xla"]["frames_per_s"] > 0
    cudnn = ["cudnn_odd_length", "cudnn_padded_to_even", "cudnn_odd_length_tanh_gelu"]
    if jax.default_backend() == "cpu":
        assert all("cuDNN" in runs[k]["error"] for k in cudnn)
    else:
        assert all(runs[k]["rel_err_vs_xla"] < 0.05 for k in cudnn[:2])
