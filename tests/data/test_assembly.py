"""Crops written by worker processes over shared memory (`data.assembly="processes"`)."""

import json
import os
import signal
import time

import numpy as np
import pytest

from data_pipelines import assembly
from data_pipelines.loader import from_trajectories
from data_pipelines.schema import Trajectory
from seer_jax.data_specs import loader_spec

S = 32  # the tiny preset's image size


def noise_trajectory(e: int, t: int, wrist: bool = True) -> Trajectory:
    rng = np.random.default_rng(e)
    frames = rng.integers(0, 256, (t, S, S, 3), np.uint8)
    return Trajectory("mem", str(e), frames, rng.integers(0, 256, (t, S, S, 3), np.uint8) if wrist else None,
                      rng.normal(size=(t, 7)).astype(np.float32), rng.uniform(-1, 1, (t, 7)).astype(np.float32),
                      np.array([[f"traj {e}"]] * t, dtype=object), np.arange(t, dtype=np.int64))


def _batches(trajs, cfg, n, **kw):
    it = from_trajectories(trajs, loader_spec(cfg), batch_size=6, seed=3, num_workers=3, **kw)
    out = [{k: np.array(v) for k, v in next(it).items()} for _ in range(n)]
    return it, out


def _memfd_mappings(pid: int) -> int:
    with open(f"/proc/{pid}/maps") as f:
        return sum("memfd:seer-jax-assembly" in line for line in f)


def test_processes_give_the_threads_batches(tiny, monkeypatch):
    # A pool of 40 frames over 12 episodes of 9-20 steps: trajectories keep entering and leaving; one
    # episode has no wrist view (black); colour jitter runs after the crops. Arena segments of 8 frames:
    # windows span segments, and freed slots are reused.
    monkeypatch.setattr(assembly, "SEGMENT_FRAMES", 8)
    trajs = [noise_trajectory(e, 9 + e, wrist=e != 4) for e in range(12)]
    data = dict(shuffle_buffer=40, color_jitter=True, shift_mode="per_frame")
    it_t, threads = _batches(trajs, tiny(**data, assembly="threads"), 70)
    it_p, processes = _batches(trajs, tiny(**data, assembly="processes"), 70)
    crops = it_p._crops
    assert len(crops.pids) == 3
    for a, b in zip(threads, processes):
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    it_p._stop()
    counts = it_p.counts()[0]
    assert counts["episodes"] > 24  # the pool turned over: more than two epochs were read
    # every slot is free or holds a pooled trajectory's frame; the arena did not grow with what was read
    pooled = sum(len(e.traj) for e in it_p.pools[0].entries)
    assert crops.free_slots + pooled == 8 * len(crops.segments)
    assert 8 * len(crops.segments) <= 40 + 20 + 6 * 20 < 24 * 9  # pool + one episode + a batch's leavers
    # the workers map exactly the live files: the arena's segments, the batch arrays and the task table
    live = len(crops.segments) + len(crops._keys) + 1
    deadline = time.monotonic() + 10
    while any(_memfd_mappings(p) != live for p in crops.pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert [_memfd_mappings(p) for p in crops.pids] == [live] * 3
    procs = list(crops._procs)
    it_p.close()
    it_t.close()
    assert all(p.poll() is not None for p in procs)


def test_a_dead_worker_stops_the_iterator_with_its_pid(tiny):
    trajs = [noise_trajectory(e, 12) for e in range(4)]
    it = from_trajectories(trajs, loader_spec(tiny(assembly="processes")), batch_size=6, seed=0, num_workers=2,
                           prefetch=1)
    next(it)
    victim = it._crops.pids[1]
    os.kill(victim, signal.SIGKILL)
    with pytest.raises(RuntimeError, match=f"crop worker pid {victim} exited"):
        for _ in range(10):  # batches already built before the kill still come out
            next(it)
    it.close()


def test_auto_picks_processes_where_memfd_exists_and_threads_elsewhere(tiny, monkeypatch):
    trajs = [noise_trajectory(0, 9)]
    it = from_trajectories(trajs, loader_spec(tiny()), batch_size=2)  # the default, "auto", on Linux
    assert tiny().data.assembly == "auto" and it.assembly == "processes" and len(it._crops.pids) > 0
    it.close()
    monkeypatch.delattr(os, "memfd_create")
    it = from_trajectories(trajs, loader_spec(tiny()), batch_size=2)
    assert it.assembly == "threads" and next(it)["frames"].shape == (2, 7, 2, S, S, 3)
    it.close()
    with pytest.raises(RuntimeError, match="needs Linux"):
        from_trajectories(trajs, loader_spec(tiny(assembly="processes")), batch_size=2)
    with pytest.raises(ValueError, match="data.assembly='fork' is not one of"):
        from_trajectories(trajs, loader_spec(tiny(assembly="fork")), batch_size=2)


@pytest.mark.parametrize("mode", ["processes", "threads"])
def test_bench_data_command_writes_the_rates_and_the_producer_load(mode, tmp_path):
    from seer_jax.cli import main

    out = tmp_path / "bench.json"
    assert main(["bench", "data", "--episodes", "4", "--steps", "12", "--image-size", "32", "--batch", "8",
                 "--seconds", "0.5", "--shuffle-buffer", "100", "--workers", "2", "--assembly", mode,
                 "--data-dir", str(tmp_path / "set"), "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    r = report["result"]
    assert r["assembly"] == mode and report["config"]["assembly"] == mode
    assert r["windows"] == 8 * r["batches"] and r["batches"] >= 2
    assert r["windows_per_s"] == pytest.approx(r["windows"] / r["elapsed_s"], rel=0.01)
    assert r["decode_frames_per_s"] > 0 and r["assemble_windows_per_s"] > 0
    assert 0.0 < r["producer_cpu_fraction"] <= 1.05  # one thread's CPU seconds per second
    assert r["counts"][0]["episodes"] >= 1 and report["git_commit"]
