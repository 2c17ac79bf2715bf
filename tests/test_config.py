"""Presets are consistent, overrides change what they name, configs round-trip through JSON."""

import subprocess
import sys

import pytest

from seer_jax.config import PRESETS, from_json, get_preset, override, to_json


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_every_preset_window_holds_its_targets(name):
    cfg = get_preset(name)
    m, d = cfg.model, cfg.data
    assert d.window >= m.seq_len
    assert d.window >= m.supervised_steps + d.future_steps, "foresight targets t + n must lie in the window"
    assert cfg.train.batch_size % cfg.train.grad_accum == 0
    if m.atten_goal:
        assert cfg.train.phase == "pretrain" and d.goal_offset == m.atten_goal


def test_paper_recipes():
    ft, pt = get_preset("calvin_finetune"), get_preset("calvin_pretrain")
    assert (ft.model.seq_len, ft.data.window, ft.train.lr) == (10, 13, 1e-3)
    assert (pt.model.seq_len, pt.data.window, pt.train.lr, pt.model.supervised_steps) == (14, 17, 1e-4, 10)
    lp = get_preset("libero_pretrain").model
    assert (lp.seq_len, lp.mask_l_obs_ratio, lp.gripper_width) == (11, 0.5, True)
    assert get_preset("calvin_large_pretrain").model.attn_robot_proprio_state


def test_override_and_round_trip():
    cfg = override(get_preset("tiny"), ["train.lr=3e-4", "model.seq_len=3", "data.pad_mask=false",
                                        "data.datasets=a,b"])
    assert cfg.train.lr == 3e-4 and cfg.model.seq_len == 3 and cfg.data.pad_mask is False
    assert cfg.data.datasets == ("a", "b")
    assert from_json(to_json(cfg)) == cfg
    for bad, msg in [("train.nope=1", "no field"), ("lr=1", "section.field"), ("train.lr=abc", "expected float"),
                     ("model.num_obs_token_per_image=5", "perfect square")]:
        with pytest.raises(ValueError, match=msg):
            override(cfg, [bad])
    with pytest.raises(KeyError, match="known presets"):
        get_preset("nope")


def test_cli_info_json_counts():
    import json

    out = subprocess.run([sys.executable, "-m", "seer_jax.cli", "info", "--preset", "seer", "--json"],
                         capture_output=True, text=True, check=True).stdout
    report = json.loads(out)
    assert abs(report["trainable"] - 67.28e6) / 67.28e6 < 1e-3
    assert report["modules"]["vision_encoder"]["trainable"] is False
    out = subprocess.run([sys.executable, "-m", "seer_jax.cli", "info", "--preset", "seer_large", "--json"],
                         capture_output=True, text=True, check=True).stdout
    assert abs(json.loads(out)["trainable"] - 354.9e6) / 354.9e6 < 2e-3
