import numpy as np
import pytest

from data_pipelines.windows import WindowSpec, action_chunks, frame_indices, window_instructions, window_starts
from seer_contract.norm_stats import Normalizer


def test_starts_cover_every_step_with_masks_and_full_windows_without():
    assert window_starts(5, WindowSpec(7, 4, 3, pad_mask=True)).tolist() == [0, 1, 2, 3, 4]
    assert window_starts(10, WindowSpec(7, 4, 3, pad_mask=False)).tolist() == [0, 1, 2, 3]
    assert window_starts(5, WindowSpec(7, 4, 3, pad_mask=False)).tolist() == [0]


def test_frames_past_the_end_repeat_the_last_and_are_masked():
    idx, real = frame_indices(3, 5, 4)
    assert idx.tolist() == [3, 4, 4, 4]
    assert real.tolist() == [True, True, False, False]


def test_action_chunks_values_and_padding():
    t = 6
    action = np.arange(t * 7, dtype=np.float32).reshape(t, 7)
    action[:, 6] = [1, 1, -1, -1, 1, -1]
    chunks, mask = action_chunks(action, 2, WindowSpec(7, 4, 3))
    assert chunks.shape == (4, 3, 7) and mask.shape == (4, 3)
    np.testing.assert_array_equal(chunks[1, 2], action[2 + 1 + 2])  # chunk j of step t = action[s + t + j]
    assert mask[1].tolist() == [True, True, True] and mask[2].tolist() == [True, True, False]
    assert mask[3].tolist() == [True, False, False]
    np.testing.assert_array_equal(chunks[3, 1, :6], 0.0)  # past the end: zero arm, last gripper
    assert chunks[3, 1, 6] == action[-1, 6]


def test_window_instructions_are_distinct_non_empty_of_real_steps():
    lang = np.array([["a", ""], ["a", "b"], ["", ""], ["c", ""]], dtype=object)
    assert window_instructions(lang, 0, 3) == ["a", "b"]
    assert window_instructions(lang, 2, 5) == ["c"]
    assert window_instructions(lang, 2, 1) == []


STATS = {"mean": [0.1, -0.2, 0.0, 0.5, 0.0, 0.0, 0.0], "std": [0.5, 2.0, 1.0, 0.1, 1.0, 1e-9, 1.0],
         "q01": [-1.0, -2.0, 0.0, 0.0, -1.0, 0.0, 0.0], "q99": [1.0, 2.0, 4.0, 1.0, 1.0, 0.0, 0.0]}


def test_fixed_scaling_and_gripper_target():
    n = Normalizer("fixed", (50.0,) * 3 + (20.0,) * 3)
    a = np.array([[0.02, -0.01, 0.0, 0.05, -0.025, 0.1, -0.3], [0.0] * 6 + [0.7]], np.float32)
    out = n(a)
    np.testing.assert_allclose(out[0, :6], [1.0, -0.5, 0.0, 1.0, -0.5, 2.0], rtol=1e-6)  # no clipping
    assert out[0, 6] == 0.0 and out[1, 6] == 1.0  # gripper: 1 = open (> 0)


def test_stats_modes_and_inverse():
    rng = np.random.default_rng(0)
    a = rng.normal(0, 1, (50, 7)).astype(np.float32)
    ms = Normalizer("mean_std", (1.0,) * 6, STATS)
    np.testing.assert_allclose(ms(a)[:, 0], (a[:, 0] - 0.1) / 0.5, rtol=1e-5)
    np.testing.assert_allclose(ms(a)[:, 5], a[:, 5] / 1e-6, rtol=1e-5)  # std floored at 1e-6
    q = Normalizer("q01_q99", (1.0,) * 6, STATS)
    out = q(a)
    np.testing.assert_allclose(out[:, 2], np.clip(2 * a[:, 2] / 4.0 - 1, -1, 1), rtol=1e-5, atol=1e-6)
    assert out[:, :6].min() >= -1 and out[:, :6].max() <= 1
    inside = np.array([[0.5, 1.0, 3.0, 0.2, 0.3, 0.0]], np.float32)
    np.testing.assert_allclose(q.arm_inverse(q.arm(inside)), inside, atol=1e-5)
    np.testing.assert_allclose(ms.arm_inverse(ms.arm(inside)), inside, atol=1e-5)


def test_stats_modes_need_stats():
    with pytest.raises(ValueError, match="needs dataset stats"):
        Normalizer("q01_q99", (1.0,) * 6, None)
    with pytest.raises(ValueError, match="is not one of"):
        Normalizer("minmax", (1.0,) * 6, STATS)
