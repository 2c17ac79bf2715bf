"""Two processes x 4 CPU devices (jax.distributed, gloo) train exactly as one process with 8 devices."""

import json
import os
import socket
import subprocess
import sys

import jax
import numpy as np
import pytest

from seer_jax.checkpoint import load_checkpoint
from seer_jax.config import get_preset, override
from seer_jax.train.loop import train

ARGS = ["train.precision=fp32", "train.log_every=1", "train.checkpoint_every=3"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _losses(run):
    return [r["total"] for r in map(json.loads, open(run / "metrics.jsonl")) if r["split"] == "train"]


@pytest.mark.slow
def test_two_processes_match_one(tmp_path):
    port = _free_port()
    procs = []
    for i in range(2):
        env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4", "JAX_PLATFORMS": "cpu",
               "JAX_CPU_COLLECTIVES_IMPLEMENTATION": "gloo", "JAX_COORDINATOR_ADDRESS": f"127.0.0.1:{port}",
               "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": str(i)}
        cmd = [sys.executable, "-m", "seer_jax.cli", "train", "--config", "tiny", *ARGS, "--stop-at", "3",
               "--data", "synthetic", "--out", str(tmp_path / "two"), "--no-progress", "--no-tensorboard"]
        procs.append(subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
    outs = [p.communicate(timeout=900)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs[0][-3000:] + outs[1][-3000:]
    assert "1 processes" not in outs[0] and "2 processes" in outs[0]

    train(override(get_preset("tiny"), ARGS + ["data.datasets=synthetic"]), tmp_path / "one", stop_at=3,
          progress=False, tensorboard=False)
    np.testing.assert_allclose(_losses(tmp_path / "two"), _losses(tmp_path / "one"), rtol=1e-5)
    two = jax.device_get(load_checkpoint(tmp_path / "two", 3)["params"])
    one = jax.device_get(load_checkpoint(tmp_path / "one", 3)["params"])
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7), two, one)
