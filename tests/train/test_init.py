"""Pretrain -> fine-tune initialisation: token resets, timestep-embedding slicing, reported key mismatches."""

import json

import numpy as np
import pytest
from flax import traverse_util

from seer_jax.checkpoint import load_checkpoint, save_checkpoint
from seer_jax.config import get_preset, override
from seer_jax.train.init import InitError, init_from
from seer_jax.train.loop import train

from train_helpers import random_params, source_factory


def _pretrained(cfg):
    """Pretraining-shaped params whose [INV]/[FRS] tokens are non-zero, so a reset is visible."""
    params = random_params(cfg.model, seed=1)
    params["inv_tokens"] = np.full_like(params["inv_tokens"], 0.5)
    params["frs_tokens"] = np.full_like(params["frs_tokens"], -0.25)
    return params


def test_init_from_rules():
    pt, ft = get_preset("tiny_pretrain"), get_preset("tiny")
    assert (pt.model.seq_len, ft.model.seq_len) == (6, 4)
    old = _pretrained(pt)
    fresh = random_params(ft.model, seed=2)
    fresh["inv_tokens"], fresh["frs_tokens"] = np.zeros_like(fresh["inv_tokens"]), np.zeros_like(fresh["frs_tokens"])
    tcfg = override(ft, ["train.reset_action_token=true", "train.reset_obs_token=false"]).train
    old_plus = {**old, "action_pose_encoder": {"kernel": np.ones((7, 32), np.float32)}}
    new, report = init_from(fresh, old_plus, tcfg, source="pt")
    np.testing.assert_array_equal(new["inv_tokens"], fresh["inv_tokens"])  # reset: fresh zeros
    assert not np.any(new["inv_tokens"])
    np.testing.assert_array_equal(new["frs_tokens"], old["frs_tokens"])  # not reset: copied
    np.testing.assert_array_equal(new["timestep_embedding"], old["timestep_embedding"][:, :4])
    assert report["reset"] == ["inv_tokens"] and report["missing"] == []
    assert report["sliced"] == {"timestep_embedding": [[1, 6, 1, 32], [1, 4, 1, 32]]}
    assert report["unexpected"] == ["action_pose_encoder/kernel"]
    flat_new, flat_old = traverse_util.flatten_dict(new), traverse_util.flatten_dict(old)
    copied = [p for p in flat_new if p not in (("inv_tokens",), ("timestep_embedding",))]
    assert report["copied"] == len(copied)
    for p in copied:
        np.testing.assert_array_equal(flat_new[p], flat_old[p])

    trainable_missing = {k: v for k, v in old.items() if k != "state_encoder"}
    _, report = init_from(fresh, trainable_missing, tcfg)
    assert [m.split("/")[0] for m in report["missing"]] == ["state_encoder"] * len(report["missing"])
    with pytest.raises(InitError, match="vision_encoder"):
        init_from(fresh, {k: v for k, v in old.items() if k != "vision_encoder"}, tcfg)
    with pytest.raises(InitError, match="timestep_embedding"):  # a shorter pretraining window cannot be sliced
        init_from(_pretrained(pt), fresh, override(pt, []).train)


def test_finetune_run_starts_from_pretrain_checkpoint(tmp_path):
    pt = get_preset("tiny_pretrain")
    old = _pretrained(pt)
    save_checkpoint(tmp_path / "pt", 10, old, pt)
    ft = override(get_preset("tiny"), ["train.precision=fp32", "train.log_every=1", f"train.init_from={tmp_path}/pt",
                                       "train.reset_action_token=true", "train.reset_obs_token=true"])
    train(ft, tmp_path / "ft", stop_at=1, make_source=source_factory(8), progress=False, tensorboard=False)
    report = json.loads((tmp_path / "ft" / "init_report.json").read_text())
    assert sorted(report["reset"]) == ["frs_tokens", "inv_tokens"] and report["source_config"] == "tiny_pretrain"
    got = load_checkpoint(tmp_path / "ft", 1)["params"]  # step 1 ran at LR 0: the params are the initialisation
    assert not np.any(np.asarray(got["inv_tokens"])) and not np.any(np.asarray(got["frs_tokens"]))
    np.testing.assert_array_equal(np.asarray(got["timestep_embedding"]), old["timestep_embedding"][:, :4])
    np.testing.assert_array_equal(np.asarray(got["backbone"]["h_0"]["mlp"]["fc1"]["kernel"]),
                                  old["backbone"]["h_0"]["mlp"]["fc1"]["kernel"])
