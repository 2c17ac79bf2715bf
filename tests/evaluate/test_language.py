"""The language probe's figures on hand-made [LANG] tokens."""

import numpy as np

from seer_jax.envs.tasks import PARAPHRASES
from seer_jax.evaluate import language

TASKS = ["open_drawer", "close_drawer", "turn_on_led"]


def _fake(features_of):
    return lambda params, cfg, texts: np.stack([features_of(t) for t in texts])


def test_separated_tasks_score_perfectly(monkeypatch):
    owner = {p: i for i, t in enumerate(TASKS) for p in PARAPHRASES[t]}
    rng = np.random.default_rng(0)
    monkeypatch.setattr(language, "lang_tokens",
                        _fake(lambda t: np.eye(8)[owner[t]] * 5 + rng.normal(0, 0.1, 8)))
    r = language.probe(None, None, TASKS)
    assert r["heldout_paraphrase_accuracy"] == 1.0 and r["max_offdiag_cosine"] < 0.2
    assert np.allclose(np.diag(r["cosine"]), 1.0) and r["num_paraphrases"] == 4 * len(TASKS)


def test_one_shared_direction_scores_poorly(monkeypatch):
    rng = np.random.default_rng(1)
    monkeypatch.setattr(language, "lang_tokens", _fake(lambda t: np.ones(8) * 5 + rng.normal(0, 0.1, 8)))
    r = language.probe(None, None, TASKS)
    assert r["max_offdiag_cosine"] > 0.99 and r["heldout_paraphrase_accuracy"] < 0.75
