"""The norm stats' layouts on disk read back into one typed object, and write back as they were read."""

import numpy as np
import pytest

from seer_contract.norm_stats import DatasetNorm, Normalizer, NormStats

MEAN_STD = {"mode": "mean_std", "fixed_scale": [1.0] * 6,
            "action_stats": {"mean": [0.1, -0.2, 0.3, 0.0, 0.05, -0.05, 0.0], "std": [2.0, 0.5, 1.5, 0.1, 0.2, 0.3, 1.0],
                             "q01": [-1.0] * 7, "q99": [1.0] * 7}}
DROID = {"mode": "fixed", "fixed_scale": [50.0] * 3 + [20.0] * 3, "action_stats": {}}
SPEC = {"standardize": "my_robot", "fixed_scale": [50.0] * 6, "spec": {"control_rate_hz": 10.0}}
LOADER = {  # what data_pipelines.loader writes (one data set)
    "datasets": [{"name": "my_robot", "builder_dir": "/data/my_robot/1.0.0", "split": "train", "weight": 1.0,
                  "probability": 1.0, "spec": SPEC, "normalization": MEAN_STD,
                  "stats": {"format": "seer-jax/stats/1", "num_transitions": 40, "action": MEAN_STD["action_stats"]}}],
    "window": {"length": 7, "supervised": 4, "chunk": 3, "pad_mask": True}, "image_size": 32,
    "gripper_width": False, "language": "instruction", "batch_size_per_process": 4, "process_count": 1,
}


@pytest.mark.parametrize("layout", [LOADER, {**LOADER, "resident": {"placement": "device", "frames": 9}},
                                    MEAN_STD, None])
def test_every_layout_writes_back_as_it_was_read(layout):
    assert NormStats.from_json(layout).to_json() == layout


def test_a_feature_store_entry_travels_only_in_frozen_feature_mode():
    entry = {**LOADER["datasets"][0], "feature_store": {"dtype": "float16"}}
    assert DatasetNorm.from_json(entry).to_json() == entry
    assert "feature_store" not in DatasetNorm.from_json(LOADER["datasets"][0]).to_json()


def test_the_normaliser_of_each_layout():
    normalizer = Normalizer("mean_std", (1.0,) * 6, MEAN_STD["action_stats"])
    assert NormStats.from_json(MEAN_STD).normalizer() == normalizer
    assert NormStats.from_json(LOADER).normalizer() == normalizer
    assert NormStats.from_json(LOADER).normalizer("my_robot") == normalizer
    assert NormStats.from_json(None).normalizer().mode == "none"
    with pytest.raises(ValueError, match="no normalisation stats"):
        NormStats.from_json(None).normalizer("droid")
    with pytest.raises(ValueError, match="a single normaliser"):
        NormStats.from_json(MEAN_STD).normalizer("droid")
    with pytest.raises(ValueError, match=r"lacks \['mode'\]"):
        NormStats.from_json({"fixed_scale": [1.0] * 6}).normalizer()


def test_hand_written_entries_with_some_keys_pick_a_dataset():
    two = NormStats.from_json({"datasets": [{"name": "droid", "normalization": DROID},
                                            {"name": "calvin", "normalization": MEAN_STD}]})
    with pytest.raises(ValueError, match="choose one"):
        two.entry()
    with pytest.raises(ValueError, match="not in the normalisation stats"):
        two.entry("libero")
    assert two.entry("calvin").normalization == MEAN_STD
    np.testing.assert_allclose(two.arm_affine("droid")["arm_scale"], [0.02] * 3 + [0.05] * 3, rtol=1e-6)
    # several data sets in the same units: the first ("fixed" ignores the action stats)
    same = NormStats.from_json({"datasets": [{"name": "a", "normalization": DROID},
                                             {"name": "b", "normalization": {**DROID, "action_stats": MEAN_STD[
                                                 "action_stats"]}}]})
    assert same.entry().name == "a"
    assert NormStats.from_json(MEAN_STD).entry() is None and NormStats.from_json(None).entry() is None


def test_arm_affine_is_the_inverse():
    normalizer = Normalizer.from_metadata(MEAN_STD)
    affine = NormStats.from_json(LOADER).arm_affine()
    x = np.linspace(-1, 1, 6, dtype=np.float32)
    np.testing.assert_allclose(x * affine["arm_scale"] + affine["arm_offset"], normalizer.arm_inverse(x), rtol=1e-6)


def test_stats_and_spec_changes_for_a_resume():
    saved = NormStats.from_json(LOADER)
    assert saved.stats() == [LOADER["datasets"][0]["stats"]]
    assert NormStats.from_json(MEAN_STD).stats() is None and NormStats.from_json(None).stats() is None
    edited = NormStats.from_json({"datasets": [{**LOADER["datasets"][0], "spec": {**SPEC, "fixed_scale": [1.0] * 6}}]})
    assert saved.spec_changes(edited) == [("my_robot", ["fixed_scale"])]
    assert saved.spec_changes(saved) == [] and saved.spec_changes(NormStats.from_json(None)) == []
