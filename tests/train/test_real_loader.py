"""`seer-jax train` on the data pipelines' loader (a small RLDS set): metadata saved, exact resume."""

import json

import pytest

from seer_jax.checkpoint import load_checkpoint
from seer_jax.config import get_preset, override
from seer_jax.train.loop import train

from test_loop import FAST


@pytest.fixture(scope="module")
def rlds_dir(tmp_path_factory):
    synthetic = pytest.importorskip("seer_jax.envs.synthetic")
    return synthetic.write_synthetic(str(tmp_path_factory.mktemp("rlds")), num_episodes=4, num_steps=16,
                                     image_size=32)


def _losses(run):
    return {r["step"]: r["total"] for r in map(json.loads, open(run / "metrics.jsonl")) if r["split"] == "train"}


def test_train_and_resume_on_rlds(rlds_dir, tmp_path):
    # the same computation as test_loop's runs, so a session compiles the train step once
    # the TFDS loader itself (data.resident=auto would hold this small set resident: test_resident.py)
    cfg = override(get_preset("tiny"), FAST + [f"data.datasets={rlds_dir}", "data.resident=off"])
    kw = dict(progress=False, tensorboard=False)
    train(cfg, tmp_path / "straight", stop_at=3, **kw)
    train(cfg, tmp_path / "resumed", stop_at=2, **kw)
    train(cfg, tmp_path / "resumed", stop_at=3, resume=True, **kw)
    assert _losses(tmp_path / "straight") == _losses(tmp_path / "resumed")
    got = load_checkpoint(tmp_path / "resumed", 3)
    assert got["norm_stats"]["datasets"][0]["builder_dir"] == rlds_dir  # the loader's metadata travels along
    assert got["data_state"]["batch_index"] == 3
