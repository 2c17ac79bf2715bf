"""bridge-, fractal- and taco-like datasets through the reader: the standardized trajectories."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from data_pipelines.errors import DataError
from data_pipelines.source_tfds import TfdsSource
from data_pipelines.writer import write_rlds
from rlds_fixtures import (bridge_episode, bridge_features, colour, fractal_episode, fractal_features, taco_episode,
                           taco_features)


def _read_all(path, **kw):
    src = TfdsSource(path, image_size=16, **kw)
    return src, [item.trajectory for item in src.read(src.positions)]


def test_bridge(tmp_path):
    eps = [bridge_episode(e, 6) for e in range(2)]
    src, trajs = _read_all(write_rlds(tmp_path, "bridge_dataset", bridge_features(), eps))
    assert src.spec.name == "bridge"
    t = trajs[1]
    raw_a = np.stack([s["action"] for s in eps[1]["steps"]])
    raw_s = np.stack([s["observation"]["state"] for s in eps[1]["steps"]])
    np.testing.assert_allclose(t.action[:, :6], raw_a[:, :6])
    np.testing.assert_allclose(t.action[:, 6], 2 * raw_a[:, 6] - 1)  # [0, 1] with 1 = open -> +-1
    np.testing.assert_allclose(t.state[:, :6], raw_s[:, :6])
    g = 2 * raw_a[:, 6] - 1
    np.testing.assert_allclose(t.state[:, 6], np.r_[g[0], g[:-1]])  # the previous command
    assert t.wrist is None and t.primary.shape == (6, 16, 16, 3)
    np.testing.assert_allclose(t.primary[3].reshape(-1, 3).mean(0), colour(1, 3), atol=3)
    assert t.language[:, 0].tolist() == ["bridge task 1"] * 6


def test_fractal(tmp_path):
    grip = np.array([0, 0, 1, 0, 0, -1, 0], np.float32)  # close at step 2, open at step 5
    ep = fractal_episode(0, 7, grip)
    _, (t,) = _read_all(write_rlds(tmp_path, "fractal20220817_data", fractal_features(), [ep]))
    assert t.action[:, 6].tolist() == [1, 1, -1, -1, -1, 1, 1]
    wv = np.stack([s["action"]["world_vector"] for s in ep["steps"]])
    np.testing.assert_allclose(t.action[:, :3], wv)
    pose = np.stack([s["observation"]["base_pose_tool_reached"] for s in ep["steps"]]).astype(np.float64)
    np.testing.assert_allclose(t.state[:, 3:6], Rotation.from_quat(pose[:, 3:]).as_euler("xyz"), atol=1e-5)
    assert t.state[:, 6].tolist() == [1, 1, 1, -1, -1, -1, -1]  # gripper_closed >= 0.5 from step 3
    assert t.language[0, 0] == "pick coke"


def test_taco_play(tmp_path):
    eps = [taco_episode(0, 5)]
    _, (t,) = _read_all(write_rlds(tmp_path, "taco_play", taco_features(), eps))
    obs = np.stack([s["observation"]["robot_obs"] for s in eps[0]["steps"]])
    rel = np.stack([s["action"]["rel_actions_world"] for s in eps[0]["steps"]])
    np.testing.assert_allclose(t.state[:, :6], obs[:, :6])
    assert t.state[:, 6].tolist() == [1, 1, 1, -1, -1]
    np.testing.assert_allclose(t.action, rel)
    assert t.wrist.shape == (5, 16, 16, 3)  # 21x21 wrist frames resized to the model size
    np.testing.assert_allclose(t.wrist[2].reshape(-1, 3).mean(0), colour(1, 2), atol=3)


def test_unknown_layout_and_spec_mismatch_stop_at_open(tmp_path):
    path = write_rlds(tmp_path, "my_robot", taco_features(), [taco_episode(0, 3)])
    assert TfdsSource(path, image_size=16).spec.name == "taco_play"  # found by its keys
    with pytest.raises(DataError, match=r"dataset 'my_robot' key steps/observation/cartesian_position: missing "
                                        r"from the FeaturesDict"):
        TfdsSource(path + "@droid", image_size=16)
    with pytest.raises(KeyError, match="unknown dataset spec 'nope'"):
        TfdsSource(path + "@nope", image_size=16)


def test_split_slicing_selects_episodes(tmp_path):
    eps = [bridge_episode(e, 3 + e) for e in range(4)]
    path = write_rlds(tmp_path, "bridge_dataset", bridge_features(), eps, num_shards=2)
    src = TfdsSource(path, split="train[1:3]", image_size=16)
    assert len(src) == 2
    assert [len(i.trajectory) for i in src.read(src.positions)] == [4, 5]
    assert [len(i.trajectory) for i in TfdsSource(path, split="train[75%:]", image_size=16).read([0])] == [6]
