"""Augmentation (random shift, crop, jitter) and the in-memory iterator, on frames that encode positions."""

import numpy as np
import pytest

from data_pipelines import augment as aug
from data_pipelines.errors import DataError
from data_pipelines.loader import from_trajectories
from data_pipelines.schema import Trajectory
from seer_jax.data_specs import loader_spec

S = 32  # the tiny preset's image size; pads 2 (static) and 1 (wrist)


def gradient_trajectory(e: int, t: int, size: int = S) -> Trajectory:
    y, x = np.mgrid[:size, :size]
    frames = np.stack([np.stack([y * 4, x * 4, np.full_like(y, k)], -1) for k in range(t)]).astype(np.uint8)
    state = np.zeros((t, 7), np.float32)
    state[:, 0] = e + np.arange(t) / 1000.0
    state[:, 6] = 1.0
    rng = np.random.default_rng(e)
    action = rng.uniform(-1, 1, (t, 7)).astype(np.float32)
    lang = np.array([[f"traj {e}"]] * t, dtype=object)
    return Trajectory("mem", str(e), frames, frames.copy(), state, action, lang, np.arange(t, dtype=np.int64))


def _origin(state_x: float) -> tuple[int, int]:
    e = int(np.floor(state_x + 1e-6))
    return e, int(round((state_x - e) * 1000))


@pytest.mark.parametrize("mode,assembly", [("per_frame", "threads"), ("per_window", "threads"),
                                           ("per_frame", "processes")])
def test_random_shift_is_a_crop_of_the_edge_padded_frame(mode, assembly, tiny):
    trajs = [gradient_trajectory(e, 9) for e in range(3)]
    it = from_trajectories(trajs, loader_spec(tiny(shift_mode=mode, assembly=assembly)), batch_size=16, seed=0)
    b = next(it)
    per_window_same = []
    for i in range(16):
        e, start = _origin(b["state"][i, 0, 0])
        offs = []
        for f in range(b["frames"].shape[1]):
            step = min(start + f, 8)
            for v, pad in ((0, 2), (1, 1)):
                out = b["frames"][i, f, v]
                assert (out[..., 2] == step).all()
                oy, ox = int(out[5, 5, 0]) // 4 - 5 + pad, int(out[5, 5, 1]) // 4 - 5 + pad
                assert 1 <= oy <= 2 * pad and 1 <= ox <= 2 * pad  # the reference's {1, ..., 2 pad}
                padded = aug.pad_edge(trajs[e].primary[step:step + 1], pad)[0]
                np.testing.assert_array_equal(out, padded[oy:oy + S, ox:ox + S])
                offs.append((v, oy, ox))
        static = {o for o in offs if o[0] == 0}
        per_window_same.append(len(static) == 1)
    if mode == "per_window":
        assert all(per_window_same)
    else:
        assert not all(per_window_same)
    it.close()


@pytest.mark.parametrize("pad", [0, 1, 3])
def test_pad_edge_is_numpys_edge_mode(pad):
    frames = np.random.default_rng(pad).integers(0, 256, (3, 5, 7, 3), dtype=np.uint8)
    np.testing.assert_array_equal(aug.pad_edge(frames, pad),
                                  np.pad(frames, ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge"))


def test_no_augmentation_gives_the_frames(tiny):
    trajs = [gradient_trajectory(0, 5)]
    it = from_trajectories(trajs, loader_spec(tiny()), batch_size=4, seed=0, augment=False)
    b = next(it)
    for i in range(4):
        _, start = _origin(b["state"][i, 0, 0])
        np.testing.assert_array_equal(b["frames"][i, 0, 0], trajs[0].primary[start])
    assert b["instruction"].tolist() == ["traj 0"] * 4
    it.close()


def test_crop_and_jitter_identities_and_effect(tiny):
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (3, S, S, 3), dtype=np.uint8)
    np.testing.assert_array_equal(aug.resized_crop(frames, np.tile([0, 0, 1, 1], (3, 1)).astype(np.float32)), frames)
    ident = np.tile([0.0, 1.0, 1.0, 0.0], (3, 1))
    assert np.abs(aug.jitter_colors(frames, ident).astype(int) - frames).max() <= 1
    full_turn = np.tile([0.0, 1.0, 1.0, 1.0], (3, 1))
    assert np.abs(aug.jitter_colors(frames, full_turn).astype(int) - frames).max() <= 1
    brighter = aug.jitter_colors(frames, np.tile([0.1, 1.0, 1.0, 0.0], (3, 1)))
    assert 20 < brighter.mean() - frames.mean() < 27  # +0.1 of the range, clipped at 255
    trajs = [gradient_trajectory(0, 6)]
    it = from_trajectories(trajs, loader_spec(tiny(crop_scale=0.5, color_jitter=True)), batch_size=4, seed=0)
    b = next(it)
    assert b["frames"].dtype == np.uint8 and b["frames"].shape == (4, 7, 2, S, S, 3)
    it.close()
    with pytest.raises(ValueError, match="shift_mode"):
        aug.AugmentSpec(pads=(1, 1), shift_mode="sometimes")


def test_mean_std_normalization_uses_the_stats(tiny):
    trajs = [gradient_trajectory(e, 8) for e in range(2)]
    it = from_trajectories(trajs, loader_spec(tiny(normalization="mean_std")), batch_size=8, seed=0)
    st = it.metadata["datasets"][0]["stats"]
    allact = np.concatenate([t.action for t in trajs])
    np.testing.assert_allclose(st["action"]["mean"], allact.mean(0), atol=1e-6)
    np.testing.assert_allclose(st["action"]["std"], allact.std(0), atol=1e-6)
    np.testing.assert_allclose(st["action"]["q01"], np.quantile(allact, 0.01, axis=0), atol=1e-6)
    assert st["num_transitions"] == 16 and st["num_episodes"] == 2
    b = next(it)
    mean, std = np.array(st["action"]["mean"][:6]), np.array(st["action"]["std"][:6])
    for i in range(8):
        e, start = _origin(b["state"][i, 0, 0])
        a = trajs[e].action[start]
        np.testing.assert_allclose(b["actions"][i, 0, 0, :6], (a[:6] - mean) / std, rtol=1e-4, atol=1e-5)
        assert b["actions"][i, 0, 0, 6] == float(a[6] > 0)
    it.close()


def test_memory_source_validates(tiny):
    bad = gradient_trajectory(0, 4)
    bad.state[2, 1] = np.inf
    with pytest.raises(DataError, match=r"dataset .mem. episode 0 key state: non-finite value inf at step 2"):
        it = from_trajectories([bad], loader_spec(tiny()), batch_size=2)
        next(it)
