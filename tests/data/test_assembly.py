"""Crops written by worker processes over shared memory (`data.assembly="processes"`)."""

import os
import signal
import time

import numpy as np
import pytest

from data_pipelines.loader import from_trajectories
from data_pipelines.schema import Trajectory

S = 32  # the tiny preset's image size


def noise_trajectory(e: int, t: int, wrist: bool = True) -> Trajectory:
    rng = np.random.default_rng(e)
    frames = rng.integers(0, 256, (t, S, S, 3), np.uint8)
    return Trajectory("mem", str(e), frames, rng.integers(0, 256, (t, S, S, 3), np.uint8) if wrist else None,
                      rng.normal(size=(t, 7)).astype(np.float32), rng.uniform(-1, 1, (t, 7)).astype(np.float32),
                      np.array([[f"traj {e}"]] * t, dtype=object), np.arange(t, dtype=np.int64))


def _batches(trajs, cfg, n, **kw):
    it = from_trajectories(trajs, cfg, batch_size=6, seed=3, num_workers=3, **kw)
    out = [{k: np.array(v) for k, v in next(it).items()} for _ in range(n)]
    return it, out


def _memfd_mappings(pid: int) -> int:
    with open(f"/proc/{pid}/maps") as f:
        return sum("memfd:seer-jax-assembly" in line for line in f)


def test_processes_give_the_threads_batches(tiny):
    # A pool of 40 frames over 12 episodes of 9-20 steps: trajectories keep entering and leaving; one
    # episode has no wrist view (black); colour jitter runs after the crops.
    trajs = [noise_trajectory(e, 9 + e, wrist=e != 4) for e in range(12)]
    data = dict(shuffle_buffer=40, color_jitter=True, shift_mode="per_frame")
    it_t, threads = _batches(trajs, tiny(**data, assembly="threads"), 30)
    it_p, processes = _batches(trajs, tiny(**data, assembly="processes"), 30)
    assert len(it_p._crops.pids) == 3
    for a, b in zip(threads, processes):
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert it_p.counts()[0]["episodes"] > 12  # the pool turned over: more than one epoch was read
    # what left the pools and the dropped batch arrays are unmapped from every worker: the mappings left
    # are the live ones (pool trajectories, batch arrays) plus the task table
    it_p._stop()
    live = len(it_p._crops._keys) + 1
    deadline = time.monotonic() + 10
    while any(_memfd_mappings(p) != live for p in it_p._crops.pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert [_memfd_mappings(p) for p in it_p._crops.pids] == [live] * 3
    assert live < 20
    procs = list(it_p._crops._procs)
    it_p.close()
    it_t.close()
    assert all(p.poll() is not None for p in procs)


def test_a_dead_worker_stops_the_iterator_with_its_pid(tiny):
    trajs = [noise_trajectory(e, 12) for e in range(4)]
    it = from_trajectories(trajs, tiny(assembly="processes"), batch_size=6, seed=0, num_workers=2, prefetch=1)
    next(it)
    victim = it._crops.pids[1]
    os.kill(victim, signal.SIGKILL)
    with pytest.raises(RuntimeError, match=f"crop worker pid {victim} exited"):
        for _ in range(10):  # batches already built before the kill still come out
            next(it)
    it.close()


def test_auto_picks_processes_where_memfd_exists_and_threads_elsewhere(tiny, monkeypatch):
    trajs = [noise_trajectory(0, 9)]
    it = from_trajectories(trajs, tiny(), batch_size=2)  # the default, "auto", on Linux
    assert tiny().data.assembly == "auto" and it.assembly == "processes" and len(it._crops.pids) > 0
    it.close()
    monkeypatch.delattr(os, "memfd_create")
    it = from_trajectories(trajs, tiny(), batch_size=2)
    assert it.assembly == "threads" and next(it)["frames"].shape == (2, 7, 2, S, S, 3)
    it.close()
    with pytest.raises(RuntimeError, match="needs Linux"):
        from_trajectories(trajs, tiny(assembly="processes"), batch_size=2)
    with pytest.raises(ValueError, match="data.assembly='fork' is not one of"):
        from_trajectories(trajs, tiny(assembly="fork"), batch_size=2)
