"""Foresight panels (de-normalisation for display) and the train command's config errors."""

import numpy as np
import pytest

from seer_jax.cli import main
from seer_jax.config import get_preset
from seer_jax.losses import norm_pix, patchify
from seer_jax.train.panels import _clip_normalise, denormalise_prediction, foresight_panel, unpatchify


def test_unpatchify_inverts_patchify():
    x = np.random.default_rng(0).random((2, 32, 32, 3)).astype(np.float32)
    np.testing.assert_array_equal(unpatchify(np.asarray(patchify(x, 8)), 8, 32), x)


def test_a_perfect_prediction_shows_the_target_frame():
    rng = np.random.default_rng(1)
    frame = rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)
    perfect = np.asarray(norm_pix(patchify(_clip_normalise(frame), 8)))  # what the loss's target is
    shown = denormalise_prediction(perfect, frame, 8)
    assert np.abs(shown.astype(int) - frame.astype(int)).max() <= 1
    assert np.abs(denormalise_prediction(-perfect, frame, 8).astype(int) - frame.astype(int)).max() > 50

    cfg = get_preset("tiny")
    frames = rng.integers(0, 256, (1, 7, 2, 32, 32, 3), dtype=np.uint8)
    fs = np.zeros((1, 4, 2, 16, 192), np.float32)
    panel = foresight_panel(fs, frames[:, cfg.data.future_steps:], cfg, frames)
    assert panel.shape == (64, 96, 3) and panel.dtype == np.uint8
    np.testing.assert_array_equal(panel[32:, :32], frames[0, 0, 1])  # wrist view, frame t
    np.testing.assert_array_equal(panel[:32, 32:64], frames[0, 3, 0])  # primary view, target t + n
    no_inputs = foresight_panel(fs, frames[:, cfg.data.future_steps:], cfg)  # a frozen-feature batch
    assert not no_inputs[:, :32].any()
    np.testing.assert_array_equal(no_inputs[:, 32:], panel[:, 32:])


def test_train_command_reports_config_errors(tmp_path, capsys):
    with pytest.raises(SystemExit, match="divisible by the 8 devices"):
        main(["train", "--config", "tiny", "train.batch_size=12", "--data", "synthetic", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="no field 'nope'"):
        main(["train", "--config", "tiny", "train.nope=1", "--data", "synthetic", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="unknown preset"):
        main(["train", "--config", "no_such_preset", "--out", str(tmp_path)])
