"""`seer-jax train` as a user drives it: a finished run trained longer with --resume, metrics.jsonl cut back
to the resumed step, early config errors that build nothing, and a progress bar showing the current step."""

import json
import time

import pytest

from seer_jax.checkpoint import load_checkpoint
from seer_jax.cli import main
from seer_jax.config import get_preset, override
from seer_jax.train.logger import RunLogger
from seer_jax.train.loop import TrainError, resume_config, train
from seer_jax.train.optimizer import lr_schedule

from test_loop import FAST


def _rows(run):
    return [json.loads(line) for line in open(run / "metrics.jsonl")]


def test_resume_may_change_total_steps_only():
    saved = get_preset("tiny")
    longer = override(saved, ["train.total_steps=400", "train.log_every=5"])
    merged = resume_config(saved, longer, step=200)
    assert merged.train.total_steps == 400 and merged.train.log_every == 5 and merged.train.lr == saved.train.lr
    with pytest.raises(TrainError, match="already past it"):
        resume_config(saved, override(saved, ["train.total_steps=150"]), step=200)
    with pytest.raises(TrainError, match="train.warmup_steps: checkpoint 10, given 20"):
        resume_config(saved, override(longer, ["train.warmup_steps=20"]), step=200)


@pytest.mark.parametrize("overrides, stop_at, message", [
    (["train.warmup_steps=50", "train.total_steps=10"], None, "train.warmup_steps=50 must lie in"),
    ([], 201, "--stop-at 201 is past train.total_steps=200"),
])
def test_config_errors_stop_before_anything_is_built(tmp_path, overrides, stop_at, message):
    with pytest.raises(TrainError, match=message):
        train(override(get_preset("tiny"), overrides), tmp_path / "run", stop_at=stop_at, progress=False,
              tensorboard=False)
    assert not (tmp_path / "run").exists()  # no checkpoint manager (and its threads) was started


def test_metrics_are_cut_back_to_the_resumed_step(tmp_path):
    rows = [{"step": s, "split": "train", "total": float(s)} for s in range(1, 6)] + [{"step": 4, "split": "val"}]
    text = "".join(json.dumps(r) + "\n" for r in rows) + '{"step": 6, "spl'  # a torn last line
    (tmp_path / "metrics.jsonl").write_text(text)
    RunLogger(tmp_path, 10, 3, 4, progress=False, tensorboard=False).close()
    assert [r["step"] for r in _rows(tmp_path)] == [1, 2, 3]
    logger = RunLogger(tmp_path, 10, 0, 4, progress=False, tensorboard=False)  # a fresh run starts the file anew
    logger.train(1, {"total": 0.5})
    logger.close()
    assert [(r["step"], r["total"]) for r in _rows(tmp_path)] == [(1, 0.5)]


def test_the_progress_bar_shows_the_step_just_logged(tmp_path, capsys):
    logger = RunLogger(tmp_path, 10, 0, 4, progress=True, tensorboard=False)
    for step, loss in ((1, 0.75), (2, 0.25)):
        time.sleep(0.15)  # past tqdm's refresh interval
        logger.train(step, {"total": loss, "lr": 1e-3})
    logger.close()
    drawn = capsys.readouterr().err.replace("\r", "\n").splitlines()
    assert any("2/10" in line and "loss=0.25" in line for line in drawn), drawn
    assert not any("2/10" in line and "loss=0.75" in line for line in drawn)


@pytest.mark.slow  # three compilations of the tiny train step
def test_a_finished_run_trains_longer_with_resume(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # a relative --out
    base = ["train", "--preset", "tiny", *FAST, "train.warmup_steps=1", "--data", "synthetic", "--out", "run",
            "--no-progress", "--no-tensorboard"]
    assert main([*base, "train.total_steps=2"]) == 0
    with pytest.raises(SystemExit, match="--stop-at 3 is past train.total_steps=2"):
        main([*base, "train.total_steps=2", "--resume", "--stop-at", "3"])
    with open(tmp_path / "run" / "metrics.jsonl", "a") as f:  # as if a crash came after logging step 3
        f.write(json.dumps({"step": 3, "split": "train", "total": -1.0}) + "\n")
    capsys.readouterr()
    assert main([*base, "train.total_steps=4", "--resume", "--stop-at", "3"]) == 0
    assert "train.total_steps 2 -> 4" in capsys.readouterr().out
    rows = _rows(tmp_path / "run")
    assert [r["step"] for r in rows] == [1, 2, 3] and rows[2]["total"] > 0
    longer = override(get_preset("tiny"), [*FAST, "train.warmup_steps=1", "train.total_steps=4"])
    assert rows[2]["lr"] == pytest.approx(float(lr_schedule(longer.train)(2)))  # the LR of the new schedule
    assert rows[2]["lr"] > float(lr_schedule(override(longer, ["train.total_steps=2"]).train)(2))
    assert load_checkpoint(tmp_path / "run", 3)["config"].train.total_steps == 4
    assert main([*base, "train.total_steps=4", "--resume"]) == 0
    assert [r["step"] for r in _rows(tmp_path / "run")] == [1, 2, 3, 4]
