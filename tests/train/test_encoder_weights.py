"""No silent random encoders: which encoders train is a config field, and a frozen encoder must hold loaded
weights unless the config allows random ones."""

from dataclasses import replace

import jax
import numpy as np
import pytest

from seer_jax.checkpoint import load_checkpoint, save_checkpoint
from seer_jax.config import get_preset, override
from seer_jax.train.init import InitError, check_encoder_weights, random_frozen_encoders
from seer_jax.train.loop import TrainError, train

from train_helpers import random_params, source_factory

STRICT = ["train.allow_random_frozen=false"]


def test_fresh_run_with_frozen_random_encoders_is_refused(tmp_path):
    cfg = override(get_preset("tiny"), STRICT)
    with pytest.raises(TrainError, match="vision_encoder, text_encoder would train frozen") as e:
        train(cfg, tmp_path / "run", make_source=source_factory(8), progress=False, tensorboard=False)
    assert "\n" not in str(e.value) and "train.allow_random_frozen=true" in str(e.value)
    only_text = override(cfg, ["train.train_encoders=vision_encoder"])
    with pytest.raises(TrainError, match="^text_encoder would train frozen"):
        train(only_text, tmp_path / "run2", make_source=source_factory(8), progress=False, tensorboard=False)


def test_init_from_rule():
    base = override(get_preset("tiny"), STRICT + ["train.init_from=/somewhere"])
    random_source = get_preset("tiny")  # allow_random_frozen: its frozen encoders were random
    assert random_frozen_encoders(base, random_source) == ["vision_encoder", "text_encoder"]
    with pytest.raises(InitError, match="random weights of /somewhere"):
        check_encoder_weights(base, random_source)
    trained_text = override(random_source, ["train.train_encoders=text_encoder"])
    assert random_frozen_encoders(base, trained_text) == ["vision_encoder"]
    converted = override(random_source, STRICT)  # a converted or strictly checked checkpoint
    check_encoder_weights(base, converted)
    check_encoder_weights(override(base, ["train.train_encoders=vision_encoder,text_encoder"]), random_source)


def _leaf(tree, module):
    return np.asarray(jax.tree.leaves(tree[module])[0])


@pytest.mark.parametrize("trained", [("text_encoder",), ("vision_encoder", "text_encoder")])
def test_train_encoders_are_updated_and_the_rest_is_not(tmp_path, trained):
    cfg = override(get_preset("tiny"), STRICT + ["train.precision=fp32", "train.warmup_steps=0", "train.lr=1e-2",
                                                 f"train.train_encoders={','.join(trained)}"])
    init = random_params(cfg.model, seed=3)
    save_checkpoint(tmp_path / "src", 1, init, override(cfg, ["train.train_encoders="]))
    cfg = override(cfg, [f"train.init_from={tmp_path}/src"])
    train(cfg, tmp_path / "run", stop_at=2, make_source=source_factory(8), progress=False, tensorboard=False)
    got = load_checkpoint(tmp_path / "run", 2)["params"]
    for module in ("vision_encoder", "text_encoder", "state_encoder"):
        changed = not np.array_equal(_leaf(got, module), _leaf(init, module))
        assert changed == (module in trained or module == "state_encoder"), module


@pytest.mark.parametrize("flat", [False, True])
def test_encoder_lr_scale_scales_only_the_encoders_updates(flat):
    from seer_jax.train.optimizer import make_optimizer

    t = override(get_preset("tiny"), ["train.warmup_steps=0", "train.grad_clip=0", f"train.flat_optimizer={flat}",
                                      "train.train_encoders=vision_encoder,text_encoder"]).train
    params = {"vision_encoder": {"w": np.ones(3, np.float32)}, "text_encoder": {"w": np.ones(2, np.float32)},
              "backbone": {"w": np.ones(4, np.float32)}}
    grads = jax.tree.map(lambda x: 0.5 * x, params)
    updates = {}
    for scale in (1.0, 0.1):
        tx = make_optimizer(replace(t, encoder_lr_scale=scale))
        updates[scale], _ = tx.update(grads, tx.init(params), params)
    for module in params:
        ratio = np.asarray(updates[0.1][module]["w"]) / np.asarray(updates[1.0][module]["w"])
        np.testing.assert_allclose(ratio, 0.1 if module != "backbone" else 1.0, rtol=1e-5)
    with pytest.raises(ValueError, match="encoder_lr_scale must be > 0"):
        replace(t, encoder_lr_scale=0.0)
