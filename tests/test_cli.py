"""The command line a user meets: fast --help for every command with a help line for every flag, relative
paths, overrides after --data, build-sim folders as --data, bad input rejected in one line before JAX
or TensorFlow load, and `info --checkpoint --config`."""

import argparse
import json
import os
import subprocess
import sys
import time

import pytest

from seer_jax import cli

HEAVY = ("jax", "tensorflow", "mujoco", "torch")


def _commands() -> list[list[str]]:
    """Every command and subcommand, as argv prefixes (`[]` is `seer-jax` itself)."""
    out = [[]]
    for name in cli.COMMANDS:
        parser = cli.build_parser([name])
        stack = [(parser, [])]
        while stack:
            p, path = stack.pop()
            for a in p._actions:
                if isinstance(a, argparse._SubParsersAction):
                    for sub, sp in a.choices.items():
                        if path or sub == name:
                            out.append(path + [sub])
                            stack.append((sp, path + [sub]))
    return out


COMMANDS = _commands()


def _actions(parser, path=()):
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sub, sp in a.choices.items():
                yield from _actions(sp, (*path, sub))
        elif not isinstance(a, argparse._HelpAction):
            yield path, a


def _run(args, cwd=None, timeout=60):
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    return subprocess.run([sys.executable, "-m", "seer_jax.cli", *args], capture_output=True, text=True, cwd=cwd,
                          env=env, timeout=timeout)


def test_the_command_list_is_complete():
    names = {" ".join(c) for c in COMMANDS}
    assert {"train", "data build-sim", "data stats", "bench train", "bench data", "eval sim", "eval libero",
            "export", "serve", "convert seer", "info"} <= names


def test_help_of_every_command_is_fast():
    slow = {}
    for command in COMMANDS:
        start = time.perf_counter()
        r = _run([*command, "--help"])
        elapsed = time.perf_counter() - start
        assert r.returncode == 0, (command, r.stderr)
        assert "usage: seer-jax" in r.stdout
        if elapsed >= 2.0:
            slow[" ".join(command)] = round(elapsed, 2)
    assert not slow, f"--help took 2 s or more: {slow}"


def test_building_every_parser_imports_no_jax_tensorflow_or_mujoco():
    code = ("import sys; from seer_jax import cli\n"
            "for name in cli.COMMANDS: cli.build_parser([name])\n"
            f"print([m for m in {HEAVY!r} if m in sys.modules])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_every_flag_has_a_help_line():
    missing = []
    for name in cli.COMMANDS:
        for path, action in _actions(cli.build_parser([name])):
            if path and path[0] == name and not (action.help and action.help.strip()):
                missing.append(f"{' '.join(path)} {'/'.join(action.option_strings) or action.dest}")
    assert not missing, missing


def test_help_keeps_paragraphs_and_prints_percent_signs_once():
    bench = _run(["bench", "--help"]).stdout
    assert "\n  train  the sharded train step" in bench  # the docstring's table, as written
    assert "\n\nEvery figure is measured" in bench
    libero = _run(["eval", "libero", "--help"]).stdout
    assert "95 %" in libero.replace("\n", " ") and "%%" not in libero
    assert "train[:95%]" in _run(["train", "--help"]).stdout


def test_preset_is_the_spelling_and_config_its_alias():
    for flag in ("--preset", "--config"):
        args = cli.build_parser(["train"]).parse_args(["train", flag, "tiny", "--out", "r"])
        assert args.preset == "tiny"
    args = cli.build_parser(["data"]).parse_args(["data", "precompute-features", "--config", "tiny", "--out", "f"])
    assert args.preset == "tiny"
    assert "--preset PRESET" in _run(["train", "--help"]).stdout


def test_every_command_with_a_preset_takes_overrides_the_same_way():
    """`add_preset_arguments` declares them: the positional `overrides`, which `main` also takes after an
    option (convert's --set is its documented spelling)."""
    seen = []
    for name in cli.COMMANDS:
        actions = list(_actions(cli.build_parser([name])))
        for path in {p for p, a in actions if a.dest == "preset"}:
            dests = {a.dest for p, a in actions if p == path}
            assert "overrides" in dests or (path[0] == "convert" and "set" in dests), path
            seen.append(" ".join(path))
    assert {"train", "bench train", "bench infer", "bench flops", "eval language", "info", "export",
            "data precompute-features", "convert seer"} <= set(seen)
    assert cli.preset_config("tiny", ["data.weights=0.5,0.5"], "info").data.weights == (0.5, 0.5)
    with pytest.raises(SystemExit, match="^seer-jax bench train: unknown preset 'nope'"):
        cli.preset_config("nope", [], "bench train")


def _builder(root, name, version="1.0.0"):
    """A folder TFDS would take for a builder directory (only its dataset_info.json is looked at here)."""
    d = root / name / version
    d.mkdir(parents=True)
    (d / "dataset_info.json").write_text("{}")
    return d


def _config(argv, cwd):
    from seer_jax.train.cli import config_from_args

    old = os.getcwd()
    os.chdir(cwd)
    try:
        args = cli.build_parser(["train"]).parse_args(["train", "--preset", "tiny", "--out", "run", *argv])
        return config_from_args(args, "train")
    finally:
        os.chdir(old)


def test_relative_data_paths_and_overrides_after_data(tmp_path):
    demos = _builder(tmp_path / "out" / "data", "playtable_demos")
    cfg = _config(["--data", "out/data/playtable_demos", "train.lr=3e-4", "model.seq_len=3"], tmp_path)
    assert cfg.data.datasets == (str(demos),) and os.path.isabs(cfg.data.datasets[0])
    assert cfg.train.lr == 3e-4 and cfg.model.seq_len == 3
    cfg = _config(["--data", "out/data/playtable_demos/1.0.0@sim", "data.data_dir=out"], tmp_path)
    assert cfg.data.datasets == (f"{demos}@sim",) and cfg.data.data_dir == str(tmp_path / "out")


def test_a_build_sim_folder_stands_for_its_one_data_set_or_names_them(tmp_path):
    demos = _builder(tmp_path / "one", "playtable_demos")
    (tmp_path / "one" / "downloads").mkdir()  # what TFDS leaves beside the data sets
    assert _config(["--data", "one"], tmp_path).data.datasets == (str(demos),)
    _builder(tmp_path / "two", "playtable_demos")
    _builder(tmp_path / "two", "playtable_play")
    with pytest.raises(SystemExit) as e:
        _config(["--data", "two"], tmp_path)
    message = str(e.value)
    assert "playtable_demos, playtable_play" in message and str(tmp_path / "two" / "playtable_play") in message


def test_bad_data_entries_are_named(tmp_path):
    with pytest.raises(SystemExit, match="dataset 'nowhere' not found"):
        _config(["--data", "nowhere"], tmp_path)
    with pytest.raises(SystemExit, match="neither a data set nor an override"):
        _config(["--data", "lr=3"], tmp_path)
    with pytest.raises(SystemExit, match="train has no field 'lrr'"):
        _config(["--data", "synthetic", "train.lrr=3"], tmp_path)


def test_an_override_after_an_option_is_an_override(tmp_path, monkeypatch):
    seen = {}
    monkeypatch.setattr("seer_jax.train.cli.run", lambda args: seen.setdefault("args", args) and 0)
    cli.main(["train", "--preset", "tiny", "--out", "r", "train.lr=1e-4", "--resume", "train.seed=3"])
    assert seen["args"].overrides == ["train.lr=1e-4", "train.seed=3"] and seen["args"].resume
    with pytest.raises(SystemExit):
        cli.main(["train", "--preset", "tiny", "train.lr=1e-4", "--out", "r", "stray"])


CHECK_NO_JAX = """
import sys
from seer_jax.cli import main
try:
    main(sys.argv[1:])
except SystemExit as e:
    print(e)
print([m for m in {heavy!r} if m in sys.modules])
"""


TRAIN = ["train", "--preset", "tiny", "--out", "r"]


@pytest.mark.parametrize("argv, message", [
    (TRAIN + ["--data", "nowhere"], "seer-jax train: dataset 'nowhere' not found"),
    (TRAIN + ["--data", "synthetic", "train.warmup_steps=50", "train.total_steps=10"],
     "seer-jax train: the config cannot train: train.warmup_steps=50 must lie in [0, train.total_steps=10]"),
    (TRAIN + ["--data", "synthetic", "--stop-at", "300"],
     "seer-jax train: the config cannot train: --stop-at 300 is past train.total_steps=200"),
    (TRAIN + ["--data", "synthetic", "--preset", "no_such"], "seer-jax train: unknown preset"),
    (["data", "stats", "nowhere"], "seer-jax data stats: dataset 'nowhere' not found"),
    (["data", "inspect", "nowhere"], "seer-jax data inspect: dataset 'nowhere' not found"),
    (["data", "stats", "nowhere@my_robot.toml"], "seer-jax data stats: spec file 'my_robot.toml' not found"),
    (["data", "precompute-features", "--preset", "tiny", "--data", "nowhere", "--out", "f"],
     "seer-jax data precompute-features: dataset 'nowhere' not found"),
    (["data", "precompute-features", "--preset", "tiny", "--out", "f", "data.resident=yes"],
     "seer-jax data precompute-features: data.resident='yes' is not one of 'auto', 'on', 'off'"),
    (["info", "--preset", "tiny", "data.weights=0.5,abc"],
     "seer-jax info: data.weights: expected comma-separated float values, got '0.5,abc'"),
    (["info", "--preset", "tiny", "--json", "model.remat=maybe"], "seer-jax info: model.remat: expected a boolean"),
    (["info", "--checkpoint", "nowhere", "train.lr=1"], "seer-jax info: overrides (train.lr=1) apply to --preset only"),
    (["info", "--checkpoint", "nowhere"], "seer-jax info: checkpoint directory"),
    (["export", "--checkpoint", "nowhere", "--out", "e"], "seer-jax export: checkpoint directory"),
    (["serve", "--export", "nowhere"], "seer-jax serve: export directory"),
])
def test_bad_input_stops_in_one_line_before_jax_loads(tmp_path, argv, message):
    code = CHECK_NO_JAX.format(heavy=HEAVY)
    r = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 2 and lines[0].startswith(message), r.stdout + r.stderr
    assert lines[1] == "[]" and "Traceback" not in r.stderr
    assert not any(tmp_path.iterdir())  # nothing written


def test_relative_paths_read_by_the_data_pipelines(tmp_path, monkeypatch):
    synthetic = pytest.importorskip("seer_jax.envs.synthetic")
    from data_pipelines.source_tfds import TfdsSource

    synthetic.write_synthetic(str(tmp_path / "data"), num_episodes=2, num_steps=8, image_size=16)
    monkeypatch.chdir(tmp_path)
    for entry, data_dir in (("data/synthetic_playtable", None), ("data", None), ("synthetic_playtable", "data")):
        src = TfdsSource(entry, data_dir, images=False)
        assert os.path.isabs(src.builder_dir) and len(src) == 2, (entry, data_dir)


def test_info_prints_the_config_stored_in_a_checkpoint(tmp_path, capsys):
    import jax
    import numpy as np

    from seer_jax.checkpoint import save_checkpoint
    from seer_jax.config import get_preset, override, to_dict
    from seer_jax.model.seer import param_shapes

    cfg = override(get_preset("tiny"), ["train.lr=2e-4", "model.seq_len=3"])
    params = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), param_shapes(cfg.model))
    save_checkpoint(tmp_path / "ck", 7, params, cfg)
    assert cli.main(["info", "--checkpoint", str(tmp_path / "ck"), "--config", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["step"] == 7 and out["config"] == json.loads(json.dumps(to_dict(cfg)))
    assert cli.main(["info", "--checkpoint", str(tmp_path / "ck"), "--config"]) == 0
    text = capsys.readouterr().out
    assert "step: 7" in text and '"lr": 0.0002' in text
    with pytest.raises(SystemExit, match="no complete checkpoint"):
        cli.main(["info", "--checkpoint", str(tmp_path)])
