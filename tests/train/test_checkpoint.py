"""Checkpoint items, retention, restore with shardings, and describe (CPU, tiny preset shapes)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.sharding import NamedSharding, PartitionSpec as P

from seer_jax.checkpoint import (CheckpointError, CheckpointManager, describe_checkpoint, load_checkpoint,
                             save_checkpoint)
from seer_jax.config import get_preset, to_dict
from seer_jax.model.seer import count_params, split_frozen

from train_helpers import random_params


def test_save_load_roundtrip_and_describe(tmp_path):
    cfg = get_preset("tiny")
    params = random_params(cfg.model)
    stats = {"action": {"mean": np.arange(7, dtype=np.float32), "std": np.ones(7)}}
    save_checkpoint(tmp_path / "ck", 5, params, cfg, norm_stats=stats)
    got = load_checkpoint(tmp_path / "ck")
    assert got["step"] == 5 and got["config"] == cfg and got["train_state"] is None
    assert got["norm_stats"]["action"]["mean"] == list(range(7))
    jax.tree.map(lambda a, b: np.testing.assert_array_equal(np.asarray(a), np.asarray(b)), params, got["params"])
    # the step directory and a run directory holding checkpoints/ resolve too
    assert load_checkpoint(tmp_path / "ck" / "5")["step"] == 5
    info = describe_checkpoint(tmp_path / "ck")
    trainable, frozen = split_frozen(params)
    assert info["steps"] == [5] and info["config_name"] == "tiny"
    assert (info["params_trainable"], info["params_frozen"]) == (count_params(trainable), count_params(frozen))
    assert info["has_norm_stats"] and not info["has_train_state"]
    with pytest.raises(CheckpointError, match="no train state"):
        load_checkpoint(tmp_path / "ck", load_train_state=True)
    with pytest.raises(CheckpointError, match="already exists"):
        save_checkpoint(tmp_path / "ck", 5, params, cfg)
    with pytest.raises(CheckpointError, match="saved steps"):
        load_checkpoint(tmp_path / "ck", step=4)


def test_config_dict_is_validated(tmp_path):
    cfg = get_preset("tiny")
    bad = to_dict(cfg)
    bad["train"]["no_such_field"] = 1
    with pytest.raises(ValueError, match="no_such_field"):
        save_checkpoint(tmp_path, 1, {"w": jnp.ones(3)}, bad)


def test_restore_onto_target_shardings(tmp_path):
    mesh = jax.sharding.Mesh(np.array(jax.devices()[:8]).reshape(4, 2), ("data", "fsdp"))
    params = {"w": jnp.arange(64.0).reshape(16, 4), "b": jnp.ones(4)}
    save_checkpoint(tmp_path, 1, params, get_preset("tiny"))
    shardings = {"w": NamedSharding(mesh, P("fsdp", None)), "b": NamedSharding(mesh, P())}
    got = load_checkpoint(tmp_path, shardings=shardings)["params"]
    assert got["w"].sharding == shardings["w"] and got["w"].addressable_shards[0].data.shape == (8, 4)
    np.testing.assert_array_equal(np.asarray(got["w"]), np.asarray(params["w"]))
    with pytest.raises(CheckpointError, match="do not match"):
        load_checkpoint(tmp_path, shardings={"w": shardings["w"]})


def test_keep_last_and_keep_every(tmp_path):
    cfg = get_preset("tiny")
    with CheckpointManager(tmp_path, keep_last=2, keep_every=4) as m:
        for step in range(1, 11):
            m.save(step, {"w": jnp.full(3, step)}, cfg, train_state={"step": jnp.asarray(step)},
                   data_state={"epoch": np.int64(step), "offsets": np.arange(2)})
        m.wait()
        assert m.all_steps() == [4, 8, 9, 10]
        got = m.restore(train_state_target={"step": jnp.asarray(0)})
    assert got["step"] == 10 and int(got["train_state"]["step"]) == 10
    assert got["data_state"] == {"epoch": 10, "offsets": [0, 1]}
    np.testing.assert_array_equal(np.asarray(got["params"]["w"]), np.full(3, 10))
