"""DROID 1.0.1 end to end: exact FeaturesDict on disk -> batches; values recomputed independently."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from data_pipelines.loader import make_iterator
from seer_jax.data_specs import loader_spec
from rlds_fixtures import colour, droid_episode, write_droid

LENGTHS = (12, 9, 15)  # episode 1 is a failure and must be filtered


@pytest.fixture(scope="module")
def droid_dir(tmp_path_factory):
    return write_droid(str(tmp_path_factory.mktemp("droid")), LENGTHS, failures=(1,))


def _expected_actions(e: int, start: int, kp: int, a: int):
    ep = droid_episode(e, LENGTHS[e], success=True)
    steps = ep["steps"]
    obs0 = steps[0]["observation"]["cartesian_position"]
    targets = [s["action_dict"]["cartesian_position"] for s in steps]

    def mat(p):
        m = np.eye(4)
        m[:3, :3] = Rotation.from_euler("xyz", p[3:]).as_matrix()
        m[:3, 3] = p[:3]
        return m

    out = np.zeros((kp, a, 7))
    mask = np.zeros((kp, a), bool)
    for t in range(kp):
        for j in range(a):
            k = start + t + j
            if k >= len(steps):
                out[t, j, 6] = 1.0 - 2.0 * steps[-1]["action_dict"]["gripper_position"][0] > 0
                continue
            prev = obs0 if k == 0 else targets[k - 1]
            rel = np.linalg.inv(mat(prev)) @ mat(targets[k])
            out[t, j, :3] = rel[:3, 3] / 0.02
            out[t, j, 3:6] = Rotation.from_matrix(rel[:3, :3]).as_euler("xyz") / 0.05
            out[t, j, 6] = float(steps[k]["action_dict"]["gripper_position"][0] < 0.5)  # 1 = open
            mask[t, j] = True
    return out, mask


def test_droid_batches_match_the_data(droid_dir, tiny):
    cfg = tiny(datasets=(droid_dir,))
    it = make_iterator(loader_spec(cfg), batch_size=9, process_index=0, process_count=1, seed=5)
    batches = [next(it) for _ in range(3)]  # 27 windows = one epoch (12 + 15 starts)
    seen = []
    kp, a, L = cfg.model.supervised_steps, cfg.model.action_pred_steps, cfg.data.window
    for b in batches:
        assert b["frames"].shape == (9, L, 2, 32, 32, 3) and b["frames"].dtype == np.uint8
        assert b["state"].shape == (9, L, 7) and b["actions"].shape == (9, kp, a, 7)
        for i in range(9):
            x0 = float(b["state"][i, 0, 0])
            e, start = int(np.floor(x0 + 1e-6)), int(round((x0 - np.floor(x0 + 1e-6)) * 1000))
            assert e in (0, 2), "the failure episode must be filtered"
            seen.append((e, start))
            t = LENGTHS[e]
            real = start + np.arange(L) < t
            assert b["frame_mask"][i].tolist() == real.tolist()
            for f in range(L):
                step = min(start + f, t - 1)
                np.testing.assert_allclose(b["frames"][i, f, 0].reshape(-1, 3).mean(0), colour(e, step), atol=3)
                np.testing.assert_allclose(b["frames"][i, f, 1].reshape(-1, 3).mean(0), colour(e + 3, step), atol=3)
            exp, mask = _expected_actions(e, start, kp, a)
            assert b["action_mask"][i].tolist() == mask.tolist()
            np.testing.assert_allclose(b["actions"][i][mask], exp[mask], rtol=1e-4, atol=1e-4)
            np.testing.assert_array_equal(b["actions"][i][~mask][:, :6], 0.0)
            # state gripper: open (+1) while the observed position is below 13/255
            g_obs = np.array([s["observation"]["gripper_position"][0] for s in droid_episode(e, t)["steps"]])
            np.testing.assert_array_equal(b["state"][i, :, 6], np.where(g_obs[np.minimum(start + np.arange(L), t - 1)]
                                                                         < 13 / 255, 1.0, -1.0))
            assert b["instruction"][i] in (f"task {e}", f"task {e} again")
    assert all(start < LENGTHS[e] for e, start in seen)
    assert {str(x) for b in batches for x in b["instruction"]} == {"task 0", "task 0 again", "task 2", "task 2 again"}
    counts = it.counts()[0]
    # the reader runs ahead of the consumer, so the failure may already have been met again next epoch
    assert list(counts["filtered"]) == ["episode_metadata/file_path does not contain 'success'"]
    assert 1 <= counts["filtered"]["episode_metadata/file_path does not contain 'success'"] <= counts["epochs_started"]
    meta = it.metadata["datasets"][0]
    assert meta["spec"]["gripper"]["open_value"] == 0.0 and meta["normalization"]["mode"] == "fixed"
    json.dumps(it.metadata)
    it.close()


def test_an_epoch_draws_every_window_once(droid_dir, tiny):
    # A pool of one trajectory at a time makes epochs contiguous: the first 27 windows are epoch 0.
    it = make_iterator(loader_spec(tiny(datasets=(droid_dir,), shuffle_buffer=1)), batch_size=9, process_index=0,
                       process_count=1, seed=3)
    x = np.concatenate([next(it)["state"][:, 0, 0] for _ in range(3)])
    seen = sorted((int(np.floor(v + 1e-6)), int(round((v - np.floor(v + 1e-6)) * 1000))) for v in x)
    assert seen == sorted([(0, s) for s in range(12)] + [(2, s) for s in range(15)])
    it.close()


@pytest.mark.parametrize("assembly", ["threads", "processes"])
def test_resume_reproduces_the_order_across_epochs(droid_dir, tiny, assembly):
    cfg = tiny(datasets=(droid_dir,), assembly=assembly)
    it = make_iterator(loader_spec(cfg), batch_size=8, process_index=0, process_count=1, seed=1)
    next(it)
    saved = json.loads(json.dumps(it.state()))  # JSON round trip, as in a checkpoint
    ahead = [next(it) for _ in range(5)]  # 40 windows: crosses the 27-window epoch boundary
    it.restore(saved)
    again = [next(it) for _ in range(5)]
    fresh = make_iterator(loader_spec(cfg), batch_size=8, process_index=0, process_count=1, seed=1)
    fresh.restore(saved)
    third = [next(fresh) for _ in range(5)]
    for x, y, z in zip(ahead, again, third):
        for k in x:
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)
            np.testing.assert_array_equal(x[k], z[k], err_msg=k)
    other = make_iterator(loader_spec(cfg), batch_size=8, process_index=0, process_count=1, seed=2)
    assert not np.array_equal(next(other)["state"], next(make_iterator(loader_spec(cfg), batch_size=8, process_index=0,
                                                                       process_count=1, seed=1))["state"])
    with pytest.raises(ValueError, match="was saved for"):
        other.restore(saved)
    for i in (it, fresh, other):
        i.close()


def test_hosts_read_disjoint_episodes(tmp_path, tiny):
    path = write_droid(str(tmp_path), lengths=(5, 6, 7, 8), failures=())
    cfg = tiny(datasets=(path,))
    seen = []
    for host in (0, 1):
        it = make_iterator(loader_spec(cfg), batch_size=8, process_index=host, process_count=2, seed=0)
        b = next(it)
        assert b["frames"].shape[0] == 4
        seen.append({int(np.floor(x + 1e-6)) for x in next(it)["state"][:, 0, 0]} | {
            int(np.floor(x + 1e-6)) for x in b["state"][:, 0, 0]})
        it.close()
    assert seen[0] <= {0, 2} and seen[1] <= {1, 3}
    with pytest.raises(ValueError, match="not divisible"):
        make_iterator(loader_spec(cfg), batch_size=7, process_index=0, process_count=2)


@pytest.mark.parametrize("assembly", ["threads", "processes"])
def test_batch_buffers_come_back_only_once_released(droid_dir, tiny, assembly):
    import weakref

    cfg = tiny(datasets=(droid_dir,), assembly=assembly)
    it = make_iterator(loader_spec(cfg), batch_size=8, process_index=0, process_count=1, seed=1)
    kept = next(it)
    kept_copy = kept["frames"].copy()
    view = next(it)["frames"][2:]  # a view holds its batch's buffer too
    view_copy = view.copy()
    refs, frames, reused = [], [], 0
    for _ in range(12):
        f = next(it)["frames"]
        block = f.base.base.obj  # the buffer under the lent array (`loader.ImageBuffers`)
        reused += any(r() is block for r in refs)
        refs.append(weakref.ref(block))
        frames.append(f.copy())
        del f, block  # released: its buffer may be filled again
    assert reused > 0, "no released buffer was reused"
    np.testing.assert_array_equal(kept["frames"], kept_copy)
    np.testing.assert_array_equal(view, view_copy)
    # the same batches as an iterator whose batches are all kept (so every one is a fresh array)
    other = make_iterator(loader_spec(cfg), batch_size=8, process_index=0, process_count=1, seed=1)
    held = [next(other) for _ in range(14)]
    np.testing.assert_array_equal(held[0]["frames"], kept_copy)
    for a, b in zip(frames, held[2:]):
        np.testing.assert_array_equal(a, b["frames"])
    it.close()
    other.close()
