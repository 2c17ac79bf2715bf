"""Bad input stops with the dataset, episode and key named; skip_bad skips, counts and reports."""

import numpy as np
import pytest

from data_pipelines.errors import DataError
from data_pipelines.loader import from_directory
from data_pipelines.source_tfds import TfdsSource
from seer_jax.data_specs import loader_spec
from seer_jax.envs.playtable_schema import playtable_features
from seer_jax.envs.synthetic import synthetic_episode
from data_pipelines.tf_setup import tfds
from data_pipelines.writer import write_rlds

CORRUPT_JPEG = b"\xff\xd8\xff\xe0\x00\x10JFIF\x00" + b"\x13" * 40


def _episodes(n=4, steps=6):
    return [synthetic_episode(i, steps, 16, seed=1) for i in range(n)]


@pytest.fixture(scope="module")
def bad_dir(tmp_path_factory):
    eps = _episodes()
    eps[1]["steps"][3]["action"] = np.array([0, 0, np.nan, 0, 0, 0, 1], np.float32)
    eps[2]["steps"][4]["observation"]["rgb_gripper"] = CORRUPT_JPEG
    return write_rlds(str(tmp_path_factory.mktemp("bad")), "playtable_bad", playtable_features(16), eps)


def test_nan_names_dataset_episode_and_key(bad_dir):
    src = TfdsSource(bad_dir, image_size=16)
    with pytest.raises(DataError, match=r"dataset 'playtable_bad' episode 1 of split 'train' \(episode_id=1\) key "
                                        r"action: non-finite value nan at step 3, dim 2"):
        list(src.read([0, 1]))


def test_corrupt_jpeg_names_the_image_key_and_step(bad_dir):
    src = TfdsSource(bad_dir, image_size=16)
    with pytest.raises(DataError, match=r"dataset 'playtable_bad' episode 2 of split 'train' key "
                                        r"steps/observation/rgb_gripper\[step 4\]: cannot decode the image"):
        list(src.read([3, 2, 0]))


def test_skip_bad_counts_and_reports(bad_dir, tiny):
    src = TfdsSource(bad_dir, image_size=16, skip_bad=True)
    items = list(src.read([1, 0, 2, 3, 2]))
    assert [i.pos for i in items] == [1, 0, 2, 3, 2]
    assert [i.trajectory is not None for i in items] == [False, True, False, True, False]
    assert all(i.bad for i in items if i.trajectory is None)
    assert "rgb_gripper[step 4]" in items[2].reason and "non-finite" in items[0].reason
    it = from_directory(bad_dir, loader_spec(tiny(skip_bad=True)), batch_size=12, process_index=0, process_count=1)
    b = next(it)
    assert b["frames"].shape[0] == 12
    counts = it.counts()[0]
    assert counts["skipped_bad"] >= 2 and len(counts["bad"]) >= 2
    it.close()


def test_bad_input_surfaces_through_the_iterator(bad_dir, tiny):
    it = from_directory(bad_dir, loader_spec(tiny()), batch_size=12, process_index=0, process_count=1)
    with pytest.raises(DataError, match="dataset 'playtable_bad' episode"):
        for _ in range(3):
            next(it)
    it.close()


def test_empty_episode_is_an_error(tmp_path):
    eps = _episodes(2)
    eps[1]["steps"] = []
    tfds.dataset_builders.store_as_tfds_dataset(  # our writer refuses empty episodes; others may not
        name="playtable_empty", version="1.0.0", features=playtable_features(16), data_dir=str(tmp_path),
        split_datasets={"train": [(str(i), e) for i, e in enumerate(eps)]}, disable_shuffling=True)
    src = TfdsSource(str(tmp_path / "playtable_empty"), image_size=16)
    with pytest.raises(DataError, match=r"episode 1 of split 'train' key steps: empty episode"):
        list(src.read([0, 1]))


def test_wrong_shape_and_missing_key_stop_at_open(tmp_path):
    from data_pipelines.writer import rlds_features
    F = tfds.features
    img = F.Image(shape=(16, 16, 3), dtype=np.uint8, encoding_format="jpeg")
    features = rlds_features({
        "observation": F.FeaturesDict({"rgb_static": img, "rgb_gripper": img,
                                       "robot_obs": F.Tensor(shape=(6,), dtype=np.float32)}),
        "action": F.Tensor(shape=(7,), dtype=np.float32), "language_instruction": F.Text()})
    ep = {"steps": [{"observation": {"rgb_static": np.zeros((16, 16, 3), np.uint8),
                                     "rgb_gripper": np.zeros((16, 16, 3), np.uint8),
                                     "robot_obs": np.zeros(6, np.float32)},
                     "action": np.zeros(7, np.float32), "language_instruction": "",
                     "is_first": True, "is_last": True, "is_terminal": True}]}
    path = write_rlds(tmp_path, "playtable_six", features, [ep])
    with pytest.raises(DataError, match=r"dataset 'playtable_six' key steps/observation/robot_obs: has per-step "
                                        r"shape \(6,\) \(6 values\); spec 'sim' reads index 6 of it as "
                                        r"state.gripper.key, so it needs at least 7"):
        TfdsSource(path, image_size=16)


def test_missing_dataset_and_split(tmp_path, bad_dir):
    with pytest.raises(FileNotFoundError, match="dataset 'nowhere' not found"):
        TfdsSource("nowhere", data_dir=str(tmp_path))
    with pytest.raises(DataError, match="split 'validation'"):
        TfdsSource(bad_dir, split="validation")
