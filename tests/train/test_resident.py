"""The resident data set (`seer_jax.train.resident`) against the TFDS loader: same windows, same batches."""

import json
from dataclasses import replace

import jax
import numpy as np
import pytest

from seer_jax.checkpoint import load_checkpoint
from seer_jax.config import get_preset, override
from seer_jax.train.data import GlobalBatches, global_batches
from seer_jax.train.loop import train
from seer_jax.train import resident as res

from test_loop import FAST

pytest.importorskip("seer_jax.envs.synthetic")
from data_pipelines import augment as aug  # noqa: E402
from data_pipelines.loader import make_iterator  # noqa: E402
from data_pipelines.windows import frame_indices  # noqa: E402
from seer_jax.data_specs import loader_spec  # noqa: E402

EPISODES, STEPS, SIZE = 4, 16, 32


def _episodes():
    """Synthetic playtable episodes; episode 1 changes instruction half-way and episode 2 has none at
    first, so windows with two, one and no instructions all occur."""
    from seer_jax.envs.synthetic import synthetic_episode

    for i in range(EPISODES):
        ep = synthetic_episode(i, STEPS, SIZE, instruction=f"task {i % 2}")
        for t, step in enumerate(ep["steps"]):
            if i == 1 and t >= STEPS // 2:
                step["language_instruction"] = "another task"
            if i == 2 and t < 10:
                step["language_instruction"] = ""
        yield ep


@pytest.fixture(scope="module")
def rlds_dir(tmp_path_factory):
    from seer_jax.envs.playtable_schema import playtable_features
    from data_pipelines.writer import write_rlds

    return write_rlds(str(tmp_path_factory.mktemp("rlds")), "synthetic_playtable", playtable_features(SIZE),
                      _episodes())


def tokenize(texts):
    """A stand-in tokenizer: the text's bytes as ids, padded to 77."""
    texts = [str(t) for t in np.asarray(texts).reshape(-1)]
    out = np.zeros((len(texts), 77), np.int32)
    for i, t in enumerate(texts):
        ids = list(t.encode())[:76]
        out[i, :len(ids) + 1] = ids + [1]
    return out


def _config(rlds_dir, *extra):
    return override(get_preset("tiny"), [f"data.datasets={rlds_dir}", "data.resident=on", *extra])


def _resident(cfg, batch_size, augment=True, split="train"):
    return res.open_resident(cfg, split, batch_size, 0, 1, cfg.data.seed, augment=augment)


def _mesh(cfg):
    from seer_jax import parallel

    return parallel.mesh_from_config(cfg.train)


def _window_of(src, state0):
    """The window row whose first frame has this state (the synthetic states are distinct)."""
    (f,) = np.flatnonzero((src.arrays["state"] == state0).all(axis=1))
    e, s = int(src.arrays["episode"][f]), int(src.arrays["step"][f])
    return src.window_id(0, int(src.episode_positions[e]), s)


@pytest.mark.parametrize("pad_mask", [True, False])
def test_batches_equal_the_loaders_for_the_same_windows(rlds_dir, pad_mask):
    cfg = _config(rlds_dir, f"data.pad_mask={str(pad_mask).lower()}")
    src = _resident(cfg, 8, augment=False)
    n = len(src.arrays["windows"])
    assert n == (EPISODES * STEPS if pad_mask else EPISODES * (STEPS - cfg.data.window + 1))
    it = make_iterator(loader_spec(cfg), batch_size=n, process_index=0, process_count=1, augment=False, num_workers=1)
    try:
        want = next(it)  # about an epoch (the loader's epochs overlap across episodes)
    finally:
        it.close()
    rows = np.array([_window_of(src, s) for s in want["state"][:, 0]])
    assert len(set(rows)) > n // 2
    # each window's instruction options are the loader's, sorted; draw the one the loader drew
    u = np.zeros(n, np.float32)
    for b, r in enumerate(rows):
        options = [src.instructions[i] for i in src.arrays["options"][r, :src.arrays["num_options"][r]]]
        assert options == sorted(options)
        if want["instruction"][b]:
            u[b] = (options.index(want["instruction"][b]) + 0.5) / len(options)
        else:
            assert options == []
    counts = np.bincount(src.arrays["num_options"][rows], minlength=3)
    assert all(counts[:3]), counts  # windows with none, one and two instructions were compared
    cfg_n = override(cfg, [f"train.batch_size={n}"])
    got = jax.device_get(res.ResidentBatches(src, cfg_n, _mesh(cfg_n), tokenize).windows_batch(rows, lang_u=u))
    got = {k: v[0] for k, v in got.items()}
    for k in ("frames", "frame_mask", "state", "actions", "action_mask"):
        assert got[k].dtype == want[k].dtype and got[k].shape == want[k].shape, k
        np.testing.assert_array_equal(got[k], want[k], err_msg=k)
    np.testing.assert_array_equal(got["text_tokens"], tokenize(want["instruction"]))
    if pad_mask:  # padded windows were among them, masked as the loader masks them
        assert not want["frame_mask"].all() and not want["action_mask"].all()
        last = int(np.flatnonzero(src.arrays["windows"][rows, 1] == STEPS - 1)[0])
        assert got["frame_mask"][last].tolist() == [True] + [False] * (cfg.data.window - 1)
        assert not got["actions"][last][~got["action_mask"][last]][:, :6].any()


def test_batch_schema_matches_global_batches(rlds_dir):
    cfg = _config(rlds_dir)
    mesh = _mesh(cfg)
    src = _resident(cfg, cfg.train.batch_size)
    ours = next(global_batches(src, cfg, mesh, tokenize))
    assert isinstance(src.global_batches(cfg, mesh, tokenize), res.ResidentBatches)
    it = make_iterator(loader_spec(cfg), process_index=0, process_count=1, num_workers=1)
    try:
        theirs = next(GlobalBatches(it, cfg, mesh, tokenize))
        loader_batch = next(it)
        assert src.metadata == {**it.metadata, "resident": src.metadata["resident"]}  # what the checkpoint keeps
    finally:
        it.close()
    assert {k: (v.dtype, v.shape, v.sharding) for k, v in ours.items()} == \
        {k: (v.dtype, v.shape, v.sharding) for k, v in theirs.items()}
    host = next(src)  # the per-host numpy schema (validation, host memory)
    assert {k: (np.asarray(v).dtype.kind, np.shape(v)) for k, v in host.items()} == \
        {k: (np.asarray(v).dtype.kind, np.shape(v)) for k, v in loader_batch.items()}
    via_host = next(GlobalBatches(src, cfg, mesh, tokenize))  # checked like the loader's batches
    assert {k: (v.dtype, v.shape) for k, v in via_host.items()} == {k: (v.dtype, v.shape) for k, v in ours.items()}


def _shifted(rlds_dir, mode, seed, *overrides):
    """(config, source, batches, spec, window length, 8 window rows across episodes and their ends, random
    shift offsets for them, the generator that drew them) of a resident set with pads 3 / 2."""
    cfg = _config(rlds_dir, f"data.shift_mode={mode}", "data.rgb_pad=3", "data.gripper_pad=2", *overrides)
    src = _resident(cfg, 8)
    batches = res.ResidentBatches(src, cfg, _mesh(cfg), tokenize)
    spec, L = batches.spec, cfg.data.window
    rows = np.array([0, 5, STEPS - 1, STEPS + 3, 2 * STEPS - 2, 3 * STEPS, 3 * STEPS + 9, 4 * STEPS - 1])
    rng = np.random.default_rng(seed)
    offsets = np.stack([rng.integers(0, 2 * p + 1, (8, L, 2)) for p in spec.pads], axis=2).astype(np.int32)
    return cfg, src, batches, spec, L, rows, offsets, rng


@pytest.mark.parametrize("mode", ["per_frame", "per_window"])
def test_shift_in_jit_is_the_augment_maths(rlds_dir, mode):
    cfg, src, batches, spec, L, rows, offsets, _ = _shifted(rlds_dir, mode, 0)
    got = jax.device_get(batches.windows_batch(rows, offsets))["frames"][0]
    a = src.arrays
    for b, r in enumerate(rows):
        e, start = a["windows"][r]
        first, T = a["ep_first"][e], a["ep_len"][e]
        views = tuple(aug.pad_edge(a["frames"][first:first + T, v], p) for v, p in enumerate(spec.pads))
        want = np.empty_like(got[b])
        aug.shift_crops(want, views, frame_indices(int(start), int(T), L)[0], offsets[b])
        np.testing.assert_array_equal(got[b], want, err_msg=f"window {r}")
    # the offsets drawn in jit: the loader's range {1, ..., 2 pad}, per frame or constant over the window
    drawn = np.concatenate([np.asarray(res.draw(spec, src.advance())[1]) for _ in range(40)])
    for v, p in enumerate(spec.pads):
        assert set(np.unique(drawn[:, :, v])) == set(range(1, 2 * p + 1))
        loader = aug.draw(np.random.default_rng(0), aug.AugmentSpec(spec.pads, mode), 64, L).offsets[:, :, v]
        assert set(np.unique(loader)) == set(np.unique(drawn[:, :, v]))
    assert (np.ptp(drawn, axis=1) == 0).all() == (mode == "per_window")
    off = res.draw(_resident(cfg, 8, augment=False).spec(cfg), np.zeros(3, np.int32))[1]
    assert (np.asarray(off) == np.asarray(spec.pads)[None, None, :, None]).all()  # no augmentation: centre crops


@pytest.mark.parametrize("mode", ["per_frame", "per_window"])
def test_colour_jitter_in_jit_is_the_augment_maths(rlds_dir, mode):
    cfg, src, batches, spec, L, rows, offsets, rng = _shifted(rlds_dir, mode, 1, "data.color_jitter=true")
    jitter = aug.draw(rng, aug.AugmentSpec(spec.pads, mode, color_jitter=True), 8, L).jitter.astype(np.float32)
    plain = jax.device_get(batches.windows_batch(rows, offsets))["frames"][0]
    got = jax.device_get(batches.windows_batch(rows, offsets, jitter=jitter))["frames"][0]
    S = plain.shape[-2]
    want = aug.jitter_colors(plain.reshape(-1, S, S, 3), jitter.reshape(-1, 4)).reshape(plain.shape)
    assert np.abs(got.astype(int) - want.astype(int)).max() <= 1  # float rounding at a .5 boundary at most
    assert (got != want).mean() < 1e-3 and (got != plain).mean() > 0.5
    # drawn in jit: the loader's ranges, per frame or constant over the window, a draw per view
    drawn = np.concatenate([np.asarray(res.draw(spec, src.advance())[3]) for _ in range(20)])
    assert drawn.shape[1:] == (L, 2, 4)
    for k, (lo, hi) in enumerate(aug.JITTER_RANGES):
        x = drawn[..., k]
        assert lo <= x.min() and x.max() <= hi and x.max() - x.min() > 0.8 * (hi - lo)
    assert (np.ptp(drawn, axis=1) == 0).all() == (mode == "per_window")
    assert not np.allclose(drawn[:, :, 0], drawn[:, :, 1])
    # off, or without augmentation (validation): no jitter drawn, and the other draws are unchanged by the option
    plain_spec = _resident(_config(rlds_dir, f"data.shift_mode={mode}", "data.rgb_pad=3", "data.gripper_pad=2"),
                           8).spec(cfg)
    i = np.array([3, 0, 3], np.int32)
    assert res.draw(plain_spec, i)[3] is None
    assert res.draw(_resident(cfg, 8, augment=False).spec(cfg), i)[3] is None
    for a, b in zip(res.draw(plain_spec, i)[:3], res.draw(spec, i)[:3]):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("n", [1, 2, 7, 64, 1000])
def test_epochs_visit_every_window_once(n):
    words = (12345, 678)
    for epoch in (0, 1):
        perm = np.asarray(res.shuffle_index(np.arange(n), np.full(n, epoch), words, n))
        assert sorted(perm) == list(range(n))
    if n >= 64:
        a, b = (np.asarray(res.shuffle_index(np.arange(n), np.full(n, e), words, n)) for e in (0, 1))
        assert (a != b).mean() > 0.9 and abs(np.corrcoef(np.arange(n), a)[0, 1]) < 0.2


def test_sampler_epochs_and_resume(rlds_dir):
    cfg = _config(rlds_dir)
    src = _resident(cfg, 8)
    spec, n = src.spec(cfg), len(src.arrays["windows"])
    seen = np.concatenate([np.asarray(res.draw(spec, src.advance())[0]) for _ in range(n // 8)])
    assert sorted(seen) == list(range(n))  # one epoch: each window once
    saved = src.state()
    after = [np.asarray(x) for x in res.draw(spec, src.advance())]
    src.restore(saved)
    again = [np.asarray(x) for x in res.draw(spec, src.advance())]
    for x, y in zip(after, again):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="TFDS loader"):
        src.restore({"format": "seer-jax/loader-state/1"})


def test_selection_and_budget(rlds_dir):
    cfg = _config(rlds_dir)
    tiny = res.Budget(device=None, host=1000, num_devices=1)
    with pytest.raises(ValueError, match="data.resident=on.*exceeds the resident budget"):
        res.resident_source(cfg, "train", 8, 0, 1, 0, budget=tiny)
    auto = override(cfg, ["data.resident=auto"])
    assert res.resident_source(auto, "train", 8, 0, 1, 0, budget=tiny) is None
    assert res.resident_source(override(cfg, ["data.resident=off"]), "train", 8, 0, 1, 0) is None
    assert res.resident_source(override(auto, ["data.crop_scale=0.5"]), "train", 8, 0, 1, 0) is None
    assert res.resident_source(override(auto, ["data.color_jitter=true"]), "train", 8, 0, 1, 0) is not None
    with pytest.raises(ValueError, match="not one of"):
        res.resident_source(override(cfg, ["data.resident=yes"]), "train", 8, 0, 1, 0)
    src = res.resident_source(auto, "train[:50%]", 8, 0, 1, 0)
    assert src.metadata["datasets"][0]["split"] == "train[:50%]"
    assert len(src.episode_positions) == EPISODES // 2 and len(src.arrays["frames"]) == EPISODES // 2 * STEPS


def _params(run):
    return jax.device_get(load_checkpoint(run / "checkpoints", 4)["params"])


def test_train_resident_and_resume_is_exact(rlds_dir, tmp_path):
    cfg = override(_config(rlds_dir), FAST + ["train.checkpoint_every=2"])
    kw = dict(progress=False, tensorboard=False, tokenizer=tokenize)
    train(cfg, tmp_path / "straight", stop_at=4, **kw)
    train(cfg, tmp_path / "resumed", stop_at=2, **kw)
    train(cfg, tmp_path / "resumed", stop_at=4, resume=True, **kw)
    a, b = _params(tmp_path / "straight"), _params(tmp_path / "resumed")
    for (path, x), y in zip(jax.tree_util.tree_leaves_with_path(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y, err_msg=jax.tree_util.keystr(path))
    got = load_checkpoint(tmp_path / "resumed", 4)
    assert got["data_state"]["format"] == res.STATE_FORMAT and got["data_state"]["batch_index"] == 4
    meta = got["norm_stats"]
    assert meta["datasets"][0]["builder_dir"] == rlds_dir and meta["resident"]["placement"] == "device"
    losses = [r["total"] for r in map(json.loads, open(tmp_path / "straight" / "metrics.jsonl"))
              if r["split"] == "train"]
    assert len(losses) == 4 and len(set(losses)) == 4  # four different batches


def test_mixture_draws_by_the_loaders_probabilities(rlds_dir):
    cfg = _config(rlds_dir)
    cfg = replace(cfg, data=replace(cfg.data, datasets=(rlds_dir, rlds_dir), weights=(1.0, 3.0)))
    src = _resident(cfg, 8)
    np.testing.assert_allclose(src.probs, [0.25, 0.75])
    assert src.window_ranges == [(0, EPISODES * STEPS), (EPISODES * STEPS, 2 * EPISODES * STEPS)]
    spec = src.spec(cfg)
    rows = np.concatenate([np.asarray(res.draw(spec, src.advance())[0]) for _ in range(100)])
    assert abs((rows >= EPISODES * STEPS).mean() - 0.75) < 0.06 and rows.min() >= 0
    assert rows.max() < 2 * EPISODES * STEPS


@pytest.mark.parametrize("compress", [True, False])
def test_saved_set_loads_back_the_same_batches(rlds_dir, tmp_path, compress):
    cfg = _config(rlds_dir)
    src = _resident(cfg, 8)
    path = src.save(str(tmp_path / "set.npz"), compress=compress)
    back = res.ResidentSource.load(path, loader_spec(cfg), 8, cfg.data.seed)
    assert sorted(back.arrays) == sorted(src.arrays)
    for k, a in src.arrays.items():
        np.testing.assert_array_equal(back.arrays[k], a, err_msg=k)
    for _ in range(3):
        mine, theirs = next(src), next(back)
        for k in mine:
            np.testing.assert_array_equal(np.asarray(theirs[k]), np.asarray(mine[k]), err_msg=k)


def test_saved_mixture_reweighed_at_load(rlds_dir, tmp_path):
    cfg = _config(rlds_dir)
    cfg = replace(cfg, data=replace(cfg.data, datasets=(rlds_dir, rlds_dir), weights=(1.0, 3.0)))
    path = _resident(cfg, 8).save(str(tmp_path / "set.npz"))
    spec = loader_spec(cfg)

    def load(weights):
        return res.ResidentSource.load(path, spec, 8, cfg.data.seed, weights=weights)

    assert load(None).probs.tolist() == [0.25, 0.75]
    np.testing.assert_allclose(load([1.0, 1.0]).probs, [0.5, 0.5])  # what weights (1, 1) give from the start
    only = load([2.0, 0.0])
    np.testing.assert_allclose(only.probs, [1.0, 0.0])
    assert [(e.weight, e.probability) for e in only.datasets] == [(2.0, 1.0), (0.0, 0.0)]
    rows = np.concatenate([np.asarray(res.draw(only.spec(cfg), only.advance())[0]) for _ in range(20)])
    assert rows.max() < EPISODES * STEPS  # the second data set is never drawn
    with pytest.raises(ValueError, match="3 weights for the 2 data sets"):
        load([1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="at least one > 0"):
        load([0.0, 0.0])
