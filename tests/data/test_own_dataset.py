"""A data set in a schema no shipped spec reads (tests/data/rlds_fixtures.py: write_foreign), used through the
user-written spec docs/examples/my_robot.toml: the commands take PATH@spec.toml, the resolved spec travels in
the stats, checkpoints and exports, and a spec edited after its stats were computed gets them computed again."""

import json
import os
import shutil

import numpy as np
import pytest

from data_pipelines import stats as stats_lib
from data_pipelines import standardize as std
from data_pipelines.loader import load_stats, make_iterator
from data_pipelines.source_tfds import TfdsSource
from seer_jax.cli import build_parser, main
from seer_jax.data_specs import loader_spec
import rlds_fixtures as rf
from test_dataset_specs import MY_ROBOT, _my_robot

FAST = ["train.precision=fp32", "train.log_every=1", "train.checkpoint_every=1", "train.warmup_steps=1",
        "train.total_steps=2", "train.eval_every=0"]


@pytest.fixture
def foreign(tmp_path):
    return rf.write_foreign(str(tmp_path / "data"))


def test_the_foreign_set_standardizes_as_its_schema_says(foreign):
    from scipy.spatial.transform import Rotation

    src = TfdsSource(f"{foreign}@{MY_ROBOT}", image_size=16)
    assert src.spec.name == "my_robot" and src.spec.wrist is None and len(src) == 4
    t = next(src.read([1])).trajectory
    ep = rf.foreign_episode(1, 10)
    obs = [s["observation"] for s in ep["steps"]]
    pos = np.stack([o["eef_position"] for o in obs]).astype(np.float64)
    rot = Rotation.from_quat(np.stack([o["eef_orientation"] for o in obs]).astype(np.float64)[:, [1, 2, 3, 0]])
    np.testing.assert_allclose(t.state[:, :3], pos, atol=1e-6)
    np.testing.assert_allclose(Rotation.from_euler("xyz", t.state[:, 3:6]).as_matrix(), rot.as_matrix(), atol=1e-5)
    assert t.state[:, 6].tolist() == [1.0] * 6 + [-1.0] * 4  # observed 0 = open lags the command by a step
    assert t.action[:, 6].tolist() == [1.0] * 5 + [-1.0] * 5
    # absolute targets -> the next target in the previous target's frame (step 0: from the observed pose)
    act = [s["action"] for s in ep["steps"]]
    tpos = np.stack([a["target_position"] for a in act]).astype(np.float64)
    trot = Rotation.from_quat(np.stack([a["target_orientation"] for a in act]).astype(np.float64)[:, [1, 2, 3, 0]])
    for k in range(10):
        p0, r0 = (pos[0], rot[0]) if k == 0 else (tpos[k - 1], trot[k - 1])
        np.testing.assert_allclose(t.action[k, :3], r0.inv().apply(tpos[k] - p0), atol=1e-5)
        np.testing.assert_allclose(Rotation.from_euler("xyz", t.action[k, 3:6]).as_matrix(),
                                   (r0.inv() * trot[k]).as_matrix(), atol=1e-5)
    assert t.language[:, 0].tolist() == ["put block 1 in the bowl"] * 10
    assert src.spec.metadata()["spec"]["control_rate_hz"] == rf.FOREIGN_RATE_HZ


def test_the_spec_travels_with_the_stats_and_the_checkpoint(foreign, tiny, tmp_path):
    import jax

    from seer_jax.checkpoint import load_checkpoint, save_checkpoint
    from seer_jax.config import get_preset
    from seer_jax.model.seer import param_shapes

    it = make_iterator(loader_spec(tiny(datasets=(f"{foreign}@{MY_ROBOT}",), normalization="q01_q99")), batch_size=4,
                       process_index=0, process_count=1)
    batch = next(it)
    meta = it.metadata
    it.close()
    assert batch["frames"].shape[0] == 4 and (batch["frames"][:, :, 1] == 0).all()  # no wrist camera: black
    want = std.get_spec(str(MY_ROBOT)).fields
    assert meta["datasets"][0]["spec"]["spec"] == want and meta["datasets"][0]["stats"]["spec"]["spec"] == want
    params = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), param_shapes(get_preset("tiny").model))
    save_checkpoint(tmp_path / "ck", 1, params, get_preset("tiny"), norm_stats=meta)
    saved = load_checkpoint(tmp_path / "ck")["norm_stats"]["datasets"][0]["spec"]
    assert saved == json.loads(json.dumps(meta["datasets"][0]["spec"]))
    spec = std.from_fields(saved["spec"], "the checkpoint")  # the same spec, rebuilt from the checkpoint alone
    assert spec.fields == want and spec.fixed_scale == (50.0,) * 3 + (20.0,) * 3


def test_stats_of_an_edited_spec_are_computed_again(foreign, tmp_path, caplog):
    path = tmp_path / "my_robot.toml"
    shutil.copy(MY_ROBOT, path)
    src = TfdsSource(f"{foreign}@{path}", images=False)
    first = load_stats(src, "train", required=True, progress=False)
    assert load_stats(src, "train", required=True, progress=False) == first  # found beside the data
    path.write_text(_my_robot(**{"delta_frame =": 'delta_frame = "world"'}))
    edited = TfdsSource(f"{foreign}@{path}", images=False)
    again = load_stats(edited, "train", required=True, progress=False)
    assert "was computed with another version of spec 'my_robot': computing it again" in caplog.text
    assert again["spec"]["spec"]["action"]["delta_frame"] == "world" and again["action"] != first["action"]
    assert stats_lib.same_spec(stats_lib.load(stats_lib.find(edited.builder_dir, "my_robot", "train")[0]), edited.spec)


def test_commands_take_a_spec_file_and_stop_in_one_line_on_a_bad_one(foreign, tmp_path, monkeypatch):
    from seer_jax.train.cli import config_from_args

    monkeypatch.chdir(tmp_path)
    shutil.copy(MY_ROBOT, "my_robot.toml")
    args = build_parser(["train"]).parse_args(["train", "--preset", "tiny", "--out", "r", "--data",
                                               f"{os.path.relpath(foreign)}@my_robot.toml"])
    cfg = config_from_args(args, "train")
    assert cfg.data.datasets == (f"{foreign}@{tmp_path / 'my_robot.toml'}",)  # both made absolute
    for spec, message in (("missing.toml", "seer-jax train: spec file 'missing.toml' not found"),
                          ("nope", "seer-jax train: unknown dataset spec 'nope'")):
        args.data = [f"{foreign}@{spec}"]
        with pytest.raises(SystemExit, match=message):
            config_from_args(args, "train")
    (tmp_path / "bad.toml").write_text(_my_robot(**{"encoding =": 'encoding = "joint_delta"'}))
    args.data = [f"{foreign}@bad.toml"]
    with pytest.raises(SystemExit) as e:
        config_from_args(args, "train")
    assert str(e.value).startswith(f"seer-jax train: {tmp_path / 'bad.toml'}: action.encoding: 'joint_delta' is "
                                   f"refused") and "\n" not in str(e.value)
    with pytest.raises(SystemExit, match=r"seer-jax data stats: .*bad.toml: action.encoding: 'joint_delta'"):
        main(["data", "stats", f"{foreign}@bad.toml"])
    assert main(["data", "stats", f"{foreign}@my_robot.toml"]) == 0
    assert stats_lib.find(foreign, "my_robot", "train")


@pytest.mark.slow  # compiles the tiny train step and the exported policy step
def test_a_foreign_set_trains_through_a_user_written_spec_into_an_export(foreign, tmp_path, monkeypatch):
    from seer_jax.checkpoint import load_checkpoint
    from seer_jax.export.reader import load_export

    monkeypatch.chdir(tmp_path)
    shutil.copy(MY_ROBOT, "my_robot.toml")
    assert main(["train", "--preset", "tiny", *FAST, "--data", f"{os.path.relpath(foreign)}@my_robot.toml",
                 "--out", "run", "--no-progress", "--no-tensorboard"]) == 0
    ckpt = load_checkpoint(tmp_path / "run")
    assert ckpt["step"] == 2 and ckpt["config"].data.datasets == (f"{foreign}@{tmp_path / 'my_robot.toml'}",)
    want = std.get_spec("my_robot.toml").metadata()
    assert ckpt["norm_stats"]["datasets"][0]["spec"] == json.loads(json.dumps(want))
    os.remove("my_robot.toml")  # the checkpoint needs the file no more
    assert main(["export", "--checkpoint", "run", "--out", "export"]) == 0
    assert json.loads((tmp_path / "export" / "norm_stats.json").read_text())["datasets"][0]["spec"]["spec"] == \
        json.loads(json.dumps(want["spec"]))
    served = load_export(tmp_path / "export").dataset_spec  # what the server sends on connect (dataset_spec)
    assert served["spec"]["control_rate_hz"] == 10.0 and served["gripper"]["open_value"] == 0.0
