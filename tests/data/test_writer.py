import numpy as np
import pytest

from seer_jax.envs.playtable_schema import playtable_features
from seer_jax.envs.synthetic import synthetic_episode
from data_pipelines.tf_setup import tfds
from data_pipelines.writer import EpisodeFormatError, write_rlds


def test_write_and_read_back_in_order(tmp_path):
    eps = [synthetic_episode(i, 4 + i, 16, seed=3) for i in range(3)]
    path = write_rlds(tmp_path, "tiny_play", playtable_features(16), eps)
    builder = tfds.builder_from_directory(path)
    assert builder.info.splits["train"].num_examples == 3
    got = list(tfds.as_numpy(builder.as_dataset(split="train")))
    assert [g["episode_metadata"]["episode_id"] for g in got] == [0, 1, 2]
    steps = list(got[2]["steps"])
    assert len(steps) == 6
    np.testing.assert_array_equal(steps[5]["action"], eps[2]["steps"][5]["action"])
    assert steps[0]["observation"]["rgb_static"].shape == (16, 16, 3)


def test_existing_dataset_needs_overwrite(tmp_path):
    eps = [synthetic_episode(0, 3, 16)]
    write_rlds(tmp_path, "again", playtable_features(16), eps)
    with pytest.raises(FileExistsError, match="already exists"):
        write_rlds(tmp_path, "again", playtable_features(16), eps)
    write_rlds(tmp_path, "again", playtable_features(16), [synthetic_episode(1, 5, 16)], overwrite=True)
    assert tfds.builder_from_directory(str(tmp_path / "again" / "1.0.0")).info.splits["train"].num_examples == 1


@pytest.mark.parametrize("mutate, message", [
    (lambda ep: ep["steps"][2]["observation"].pop("robot_obs"), r"episode 1/steps\[2\]/observation: missing key"),
    (lambda ep: ep["steps"][1].__setitem__("action", np.zeros(6, np.float32)),
     r"episode 1/steps\[1\]/action: expected shape \(7,\), got \(6,\)"),
    (lambda ep: ep["steps"].clear(), r"episode 1/steps: empty"),
    (lambda ep: ep["episode_metadata"].__setitem__("extra", 1), r"unexpected key\(s\) \['extra'\]"),
])
def test_structure_errors_name_dataset_episode_and_key(tmp_path, mutate, message):
    eps = [synthetic_episode(i, 4, 16) for i in range(2)]
    mutate(eps[1])
    with pytest.raises(EpisodeFormatError, match=message) as e:
        write_rlds(tmp_path, "broken", playtable_features(16), eps)
    assert "dataset 'broken'" in str(e.value)
