"""Presets are consistent, overrides change what they name, configs round-trip through JSON."""

import json
import re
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
    out = subprocess.run([sys.executable, "-m", "seer_jax.cli", "info", "--preset", "seer", "--json"],
                         capture_output=True, text=True, check=True).stdout
    report = json.loads(out)
    assert abs(report["trainable"] - 67.28e6) / 67.28e6 < 1e-3
    assert report["modules"]["vision_encoder"]["trainable"] is False
    out = subprocess.run([sys.executable, "-m", "seer_jax.cli", "info", "--preset", "seer_large", "--json"],
                         capture_output=True, text=True, check=True).stdout
    assert abs(json.loads(out)["trainable"] - 354.9e6) / 354.9e6 < 2e-3


def test_overrides_are_parsed_by_the_field_annotations():
    cfg = override(get_preset("tiny"), ["data.weights=0.5,2", "data.datasets=1,b", "train.train_encoders=text_encoder",
                                        "data.data_dir=None", "train.init_from=/runs/pt", "model.atten_goal=0"])
    assert cfg.data.weights == (0.5, 2.0) and all(type(w) is float for w in cfg.data.weights)  # tuple[float, ...]
    assert cfg.data.datasets == ("1", "b")  # tuple[str, ...]: items stay text
    assert cfg.train.train_encoders == ("text_encoder",) and override(cfg, ["train.train_encoders="]).train.train_encoders == ()
    assert cfg.data.data_dir is None and cfg.train.init_from == "/runs/pt"  # X | None
    assert override(cfg, ["train.init_from=none"]).train.init_from is None
    assert type(cfg.model.atten_goal) is int
    for words, value in ((("true", "1", "yes", "on", "TRUE", "On"), True), (("false", "0", "no", "off", "No"), False)):
        for word in words:
            assert override(cfg, [f"data.color_jitter={word}"]).data.color_jitter is value, word


def test_literal_fields_accept_their_choices_and_nothing_else():
    """Every enumerated field of every section: each choice passes an override and a bad one is refused with the
    path, the choices and the value."""
    from typing import Literal, get_args, get_origin

    from seer_jax.config import Config, field_types

    cfg = get_preset("tiny")
    checked = []
    for section, cls in field_types(Config).items():
        if section == "name":
            continue
        for name, hint in field_types(cls).items():
            if get_origin(hint) is not Literal:
                continue
            for choice in get_args(hint):
                assert getattr(getattr(override(cfg, [f"{section}.{name}={choice}"]), section), name) == choice
            message = f"{section}.{name}='bogus' is not one of " + ", ".join(map(repr, get_args(hint)))
            with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
                override(cfg, [f"{section}.{name}=bogus"])
            checked.append(f"{section}.{name}")
    assert {"model.attention_impl", "model.vision_gelu", "model.text_encoder", "data.shift_mode",
            "data.normalization", "data.assembly", "data.resident", "train.phase", "train.precision",
            "eval.suite"} <= set(checked)


def test_choices_are_checked_however_a_section_is_built():
    from dataclasses import replace

    from seer_jax.config import ModelConfig, TrainConfig

    with pytest.raises(ValueError, match="^model.attention_impl='flash' is not one of 'xla', 'cudnn'$"):
        ModelConfig(attention_impl="flash")
    with pytest.raises(ValueError, match=r"^train.train_encoders\[1\]='clip' is not one of 'vision_encoder', "):
        TrainConfig(train_encoders=("vision_encoder", "clip"))
    with pytest.raises(ValueError, match="^data.shift_mode='sometimes' is not one of"):
        replace(get_preset("tiny").data, shift_mode="sometimes")
    d = json.loads(to_json(get_preset("tiny")))
    d["train"]["precision"] = "fp16"
    with pytest.raises(ValueError, match="^train.precision='fp16' is not one of 'bf16', 'fp32'$"):
        from_json(json.dumps(d))


@pytest.mark.parametrize("assignment, message", [
    ("data.weights=0.5,abc", "data.weights: expected comma-separated float values, got '0.5,abc'"),
    ("data.pad_mask=maybe", "data.pad_mask: expected a boolean (true/false, 1/0, yes/no, on/off), got 'maybe'"),
    ("model.seq_len=3.5", "model.seq_len: expected int, got '3.5'"),
    ("train.lr=fast", "train.lr: expected float, got 'fast'"),
    ("data.resident=yes", "data.resident='yes' is not one of 'auto', 'on', 'off'"),
    ("train.train_encoders=vision_encoder,clip",
     "train.train_encoders[1]='clip' is not one of 'vision_encoder', 'text_encoder'"),
])
def test_a_bad_value_is_one_line_naming_path_type_and_value(assignment, message):
    with pytest.raises(ValueError) as e:
        override(get_preset("tiny"), [assignment])
    assert str(e.value) == message


def test_mixture_weights_from_the_command_line_reach_the_mixture():
    """`data.weights=0.5,0.5` (once items of text, which mixture_probabilities could not compare) through the
    loader's entries to the sampling probabilities."""
    from data_pipelines.mixtures import mixture_probabilities
    from seer_jax.data_specs import dataset_entries

    cfg = override(get_preset("tiny"), ["data.datasets=a,b", "data.weights=0.5,0.5"])
    entries = dataset_entries(cfg)
    assert entries == [("a", 0.5), ("b", 0.5)]
    assert mixture_probabilities([w for _, w in entries], [40, 20]) == pytest.approx([2 / 3, 1 / 3])
    cfg = override(cfg, ["data.weights=1,3"])  # integers' text: floats all the same
    assert mixture_probabilities([w for _, w in dataset_entries(cfg)], [40, 20]) == pytest.approx([0.4, 0.6])


def test_configs_saved_by_earlier_versions_load():
    """Their `eval` section named LIBERO-LONG "libero"; today's spelling is the LIBERO suite, libero_10."""
    old = json.loads(to_json(get_preset("libero_finetune")))
    old["eval"] = {"suite": "libero", "variant": "D", "chains": 1000, "num_envs": 256, "max_steps": 600,
                   "temporal_ensembling": True, "ensembling_temp": 0.01}
    cfg = from_json(json.dumps(old))
    assert cfg.eval.suite == "libero_10" and cfg.eval.max_steps == 600 and cfg == get_preset("libero_finetune")
    old["eval"] = {"suite": "real", "temporal_ensembling": True}
    assert from_json(json.dumps(old)).eval.suite == "real"
    del old["eval"]
    assert from_json(json.dumps(old)).eval == get_preset("tiny").eval  # no eval section: the defaults
