"""`seer-jax demo` end to end at toy sizes: data, training, evaluation on D and a training variant, report."""

import json

import pytest

from seer_jax.cli import main


@pytest.mark.slow
def test_demo_writes_a_report(tmp_path):
    out = tmp_path / "demo"
    rc = main(["demo", "--out", str(out), "--tasks", "turn_on_led,turn_off_led,open_drawer,close_drawer,"
               "move_slider_left,move_slider_right", "--episodes-per-task", "1", "--steps", "4", "--batch-size", "8",
               "--chains", "2", "--num-envs", "2", "--max-steps", "8", "train.eval_every=2"])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["eval"]) == {"seer", "seer_seen", "expert", "noop"}
    assert summary["eval"]["seer_seen"]["variant"] == "A" and summary["eval"]["seer"]["variant"] == "D"
    for m in summary["eval"].values():
        assert m["num_chains"] == 2 and set(m["tasks"]) <= {"turn_on_led", "turn_off_led", "open_drawer",
                                                             "close_drawer", "move_slider_left", "move_slider_right"}
    report = (out / "report.md").read_text()
    for piece in ("losses.png", "foresight.png", "eval_seer/chains.png", "training variant A"):
        assert piece in report
    assert (out / "losses.png").stat().st_size > 0 and (out / "foresight.png").stat().st_size > 0


def test_a_bad_override_stops_the_demo_before_it_builds_anything(tmp_path):
    out = tmp_path / "demo"
    with pytest.raises(SystemExit, match=r"^seer-jax demo: train\.lr: expected float, got 'abc'$"):
        main(["demo", "--out", str(out), "--steps", "3", "train.lr=abc"])
    assert not out.exists()
