"""An unreadable latest checkpoint: --resume restores the previous committed step, says so, and sets the bad
step aside so the run saves it again."""

import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from seer_jax.checkpoint import CheckpointError, CheckpointManager, load_checkpoint, save_checkpoint
from seer_jax.config import get_preset, override
from seer_jax.train.loop import train

SYNTHETIC = ["data.datasets=synthetic", "train.precision=fp32", "train.log_every=1", "train.checkpoint_every=2",
             "train.keep_last=10"]


def _truncate_largest(step_dir: Path, item: str = "params") -> Path:
    files = [p for p in (step_dir / item).rglob("*") if p.is_file()]
    biggest = max(files, key=lambda p: p.stat().st_size)
    data = biggest.read_bytes()
    biggest.write_bytes(data[: len(data) // 2])
    return biggest


def test_resume_falls_back_to_the_previous_step(tmp_path, capsys):
    cfg = override(get_preset("tiny"), SYNTHETIC)
    train(cfg, tmp_path, stop_at=4, progress=False, tensorboard=False)
    root = tmp_path / "checkpoints"
    with CheckpointManager(root, read_only=True) as m:
        assert m.all_steps() == [2, 4]
    clean = jax.device_get(load_checkpoint(root, 4)["params"])
    _truncate_largest(root / "4")
    with pytest.raises(Exception):  # the step really is unreadable
        load_checkpoint(root, 4)
    capsys.readouterr()

    result = train(cfg, tmp_path, resume=True, stop_at=4, progress=False, tensorboard=False)
    out = capsys.readouterr().out
    assert f"checkpoint step 4 in {root} cannot be read" in out
    assert f"moved it to {tmp_path / 'checkpoints_unreadable' / '4'}" in out
    assert "restored step 2, the newest committed step that reads" in out
    assert f"resumed from {root}/2" in out
    assert result["step"] == 4 and (tmp_path / "checkpoints_unreadable" / "4" / "params").is_dir()
    # step 4 was trained again from step 2 (the same batches) and saved again
    got = load_checkpoint(root, 4, load_train_state=True)
    assert int(got["train_state"]["step"]) == 4 and got["data_state"] == {"position": 4}
    jax.tree.map(lambda a, b: np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-6),
                 jax.device_get(got["params"]), clean)


def test_restore_latest_on_a_broken_config_and_when_nothing_reads(tmp_path):
    cfg = get_preset("tiny")
    for step in (1, 2, 3):
        save_checkpoint(tmp_path, step, {"w": jnp.full(8, float(step))}, cfg)
    (tmp_path / "3" / "config" / "metadata").write_text('{"name": "ti')  # a JSON item cut short
    with CheckpointManager(tmp_path, read_only=True) as m:
        got = m.restore_latest()
    assert got["step"] == 2 and float(got["params"]["w"][0]) == 2.0
    assert len(got["skipped"]) == 1 and got["skipped"][0].startswith(f"checkpoint step 3 in {tmp_path} cannot be read")
    assert os.path.isdir(tmp_path / "3")  # a read-only restore moves nothing

    for step in (1, 2):
        _truncate_largest(tmp_path / str(step))
    with CheckpointManager(tmp_path, read_only=True) as m:
        with pytest.raises(CheckpointError, match=r"no step in .* can be read \(step 3: .*; step 2: .*; step 1: "):
            m.restore_latest()
