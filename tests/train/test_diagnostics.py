"""Validation's decision-step losses (right vs wrong instruction) and the default held-out validation split."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from seer_jax.config import get_preset, override
from seer_jax.train.diagnostics import (DECISION_STEPS, decision_inputs, decision_mask, decision_metrics, decision_sums,
                                        wrong_partners)
from seer_jax.train import loop
from seer_jax.train.loop import TrainError, resolve_splits, train

from test_loop import FAST
from train_helpers import source_factory


def test_wrong_partner_is_the_next_sample_of_another_task():
    # playtable paraphrases of one task are one task: "pull the drawer open" is no wrong instruction for
    # "open the drawer"
    texts = ["open the drawer", "pull the drawer open", "close the drawer", "open the drawer"]
    assert wrong_partners(texts).tolist() == [2, 2, 3, 2]
    # other texts group by text; a batch of one text has no wrong instruction
    assert wrong_partners(["a", "a", "b"]).tolist() == [2, 2, 0]
    assert wrong_partners(["same", "same"]).tolist() == [0, 1]


def test_decision_inputs_tokens_and_steps():
    batch = {"instruction": np.array(["a", "b", "b"]), "episode_step": np.array([0, 7, 2])}
    tokens = np.array([[1, 0], [2, 0], [3, 0]], np.int32)
    extra = decision_inputs(batch, {"text_tokens": tokens})
    assert extra["episode_step"].dtype == np.int32 and extra["episode_step"].tolist() == [0, 7, 2]
    np.testing.assert_array_equal(extra["wrong_text_tokens"], tokens[[1, 0, 0]])
    assert decision_inputs({"instruction": batch["instruction"]}, {"text_tokens": tokens}) == {}  # no steps: none


def test_decision_mask_counts_episode_steps():
    m = decision_mask(jnp.array([0, 3, 10]), supervised=3, steps=5)
    assert np.asarray(m).tolist() == [[True, True, True], [True, True, False], [False, False, False]]


def test_decision_losses_on_constructed_predictions():
    # B=3 samples, K'=2 window steps, A=1 chunk step, 6 arm values. Targets are zero.
    B, kp = 3, 2
    target = np.zeros((B, kp, 1, 7), np.float32)
    right = np.zeros((B, kp, 1, 6), np.float32)
    wrong = np.zeros((B, kp, 1, 6), np.float32)
    right[0, 0] = 0.2  # sample 0 starts at episode step 3: its step 0 is a decision step ...
    wrong[0, 0] = 0.6
    right[0, 1] = wrong[0, 1] = 9.0  # ... and its step 1 (episode step 4, of 4 decision steps) is not
    right[1, 0], wrong[1, 0] = 0.4, 0.8  # sample 1, step 0: a decision step ...
    mask = np.ones((B, kp, 1), bool)
    mask[1, 1] = False  # ... and step 1 is padding
    right[1, 1] = wrong[1, 1] = 5.0
    right[2], wrong[2] = 0.1, 3.0  # sample 2 has no wrong instruction (the same tokens): left out
    tokens = np.array([[1, 5], [2, 5], [3, 5]], np.int32)
    micro = {"actions": jnp.asarray(target), "episode_step": jnp.array([3, 0, 0]),
             "text_tokens": jnp.asarray(tokens), "wrong_text_tokens": jnp.asarray(tokens[[1, 0, 2]])}
    sums = decision_sums(jnp.asarray(right), jnp.asarray(wrong), micro, jnp.asarray(mask), steps=4)
    got = decision_metrics({k: float(v) for k, v in sums.items()})
    expect_right = (0.5 * 0.2 ** 2 + 0.5 * 0.4 ** 2) / 2
    expect_wrong = (0.5 * 0.6 ** 2 + 0.5 * 0.8 ** 2) / 2
    assert got["decision_targets"] == 2
    assert got["decision_arm_right"] == pytest.approx(expect_right, rel=1e-5)
    assert got["decision_arm_wrong"] == pytest.approx(expect_wrong, rel=1e-5)
    assert got["decision_arm_gap"] == pytest.approx(expect_wrong - expect_right, rel=1e-5)
    # summed over two batches, the means weigh every target alike
    twice = decision_metrics({k: 2 * float(v) for k, v in sums.items()})
    assert twice["decision_arm_right"] == pytest.approx(expect_right, rel=1e-5) and twice["decision_targets"] == 4
    assert decision_metrics({"decision_right_sum": 0.0, "decision_wrong_sum": 0.0, "decision_count": 0.0}) == {}


INSTRUCTIONS = ("open the drawer", "turn on the green light")


@pytest.fixture(scope="module")
def two_task_rlds(tmp_path_factory):
    """An RLDS set with only a "train" split: 40 episodes of 10 steps, two instructions alternating."""
    synthetic = pytest.importorskip("seer_jax.envs.synthetic")
    from data_pipelines.writer import write_rlds

    out = str(tmp_path_factory.mktemp("two_task"))
    episodes = (synthetic.synthetic_episode(i, 10, 32, instruction=INSTRUCTIONS[i % 2]) for i in range(40))
    return write_rlds(out, "two_task_playtable", synthetic.playtable_features(32), episodes)


def test_held_out_split_when_the_data_has_no_val(two_task_rlds, monkeypatch):
    cfg = override(get_preset("tiny"), [f"data.datasets={two_task_rlds}", "train.eval_every=2"])
    said = []
    assert resolve_splits(cfg, "train", said.append) == ("train[:95%]", "train[95%:]")  # read from the data
    assert "no 'val' split" in said[0] and "train[95%:]" in said[0]
    with pytest.raises(TrainError, match="give --val-split"):
        resolve_splits(cfg, "train[:50%]", said.append)
    off = override(cfg, ["train.eval_every=0"])  # no validation: nothing held out
    assert resolve_splits(off, "train", said.append) == ("train", "val")
    for splits, expect in (({"train": 100, "val": 5}, ("train", "val")), ({"train": 5}, ("train[:-1]", "train[-1:]")),
                           ({"train": 1}, ("train", "train"))):
        monkeypatch.setattr(loop, "_dataset_splits", lambda cfg, s=splits: {"d": s})
        assert resolve_splits(cfg, "train", said.append) == expect, splits
    assert "too few episodes" in said[-1]


class WithEpisodeSteps:
    """A synthetic source whose windows say they start at episode steps 0, 1, 2, ... (as the loader's do)."""

    def __init__(self, source):
        self.source = source

    def __next__(self):
        batch = next(self.source)
        return {**batch, "episode_step": np.arange(len(batch["instruction"]), dtype=np.int32)}

    def state(self):
        return self.source.state()

    def restore(self, state):
        self.source.restore(state)


def test_decision_metrics_logged_at_validation(tmp_path):
    make = source_factory(32)
    cfg = override(get_preset("tiny"), FAST + ["train.eval_every=2"])
    train(cfg, tmp_path, stop_at=2, eval_batches=2, progress=False, tensorboard=False,
          make_source=lambda *a, **k: WithEpisodeSteps(make(*a, **k)))
    val = [r for r in map(json.loads, open(tmp_path / "metrics.jsonl")) if r["split"] == "val"]
    assert len(val) == 1
    v = val[0]
    # per batch, windows starting at episode steps 0..4 hold 4 + 4 + 3 + 2 + 1 steps below DECISION_STEPS = 5
    # (K' = 4), each with A chunk targets
    assert cfg.model.supervised_steps == 4 and DECISION_STEPS == 5
    assert v["decision_targets"] == 2 * 14 * cfg.model.action_pred_steps
    assert v["decision_arm_gap"] == pytest.approx(v["decision_arm_wrong"] - v["decision_arm_right"], abs=1e-6)
    assert v["decision_arm_wrong"] != v["decision_arm_right"]  # the instruction reaches the actions


@pytest.mark.slow
def test_decision_metrics_reach_metrics_jsonl(two_task_rlds, tmp_path, capsys):
    cfg = override(get_preset("tiny"), FAST + [f"data.datasets={two_task_rlds}", "train.eval_every=2",
                                               "train.batch_size=8"])
    result = train(cfg, tmp_path, stop_at=2, eval_batches=1, progress=False, tensorboard=False)
    assert "validating on train[95%:] (held out), training on train[:95%]" in capsys.readouterr().out
    rows = [json.loads(line) for line in open(tmp_path / "metrics.jsonl")]
    val = [r for r in rows if r["split"] == "val"]
    assert len(val) == 1 and val[0]["step"] == 2
    v = val[0]
    assert v["decision_targets"] > 0
    assert v["decision_arm_gap"] == pytest.approx(v["decision_arm_wrong"] - v["decision_arm_right"], abs=1e-6)
    assert np.isfinite([v["decision_arm_right"], v["decision_arm_wrong"], v["arm"]]).all()
    assert "decision_count" not in v and result["val"]["decision_arm_right"] == v["decision_arm_right"]
