"""Clip batches (`data.windows_per_clip` G > 1): G windows of one episode at consecutive starts share their
frames, gathered, shifted and encoded once per clip, and train exactly as the G separate windows."""

import jax
import numpy as np
import pytest
from flax import linen as nn

from seer_contract.batch import CLIP_FRAMES, clip_windows
from seer_jax import parallel
from seer_jax.config import DataConfig, override
from seer_jax.model.seer import init_params, split_frozen
from seer_jax.model.vit import MAEViT
from seer_jax.train import resident as res
from seer_jax.train import step as sp
from seer_jax.train.checks import config_problems
from seer_jax.train.loop import TrainError, open_source
from seer_jax.train.state import training_model_config

from test_loop import OVERFIT
from test_resident import EPISODES, STEPS, _config, _resident, rlds_dir, tokenize  # noqa: F401

G = 4  # tiny: batch 8 = 2 clips of 4 windows of L = 7 frames


def _mesh():
    return parallel.make_mesh(2, 1, devices=jax.devices()[:2])  # the 2 clips of a batch on 2 devices


def _batches(cfg, augment):
    src = _resident(cfg, cfg.train.batch_size, augment=augment)
    return src, res.ResidentBatches(src, cfg, _mesh(), tokenize)


def _micro(batch):
    return {k: v[0] for k, v in jax.device_get(batch).items()}


@pytest.fixture(scope="module")
def pair(rlds_dir):  # noqa: F811
    """(config, clip batches, window batches) over the same data, no augmentation."""
    cfg = _config(rlds_dir, *OVERFIT, "train.train_encoders=vision_encoder,text_encoder")
    clip_cfg = override(cfg, [f"data.windows_per_clip={G}"])
    return cfg, _batches(clip_cfg, False), _batches(cfg, False)


def _windows_of(src, clip_rows):
    return (src.clips[np.asarray(clip_rows)][:, None] + np.arange(src.windows_per_clip)).reshape(-1)


def test_clip_rows_tile_each_episode():
    episodes = np.repeat([0, 1, 2], [10, 3, 8])
    np.testing.assert_array_equal(res.clip_rows(episodes, 4), [0, 4, 6, 13, 17])  # last clips moved back
    np.testing.assert_array_equal(res.clip_rows(episodes, 1), np.arange(len(episodes)))


def test_clip_batch_trains_as_its_separate_windows(pair):
    """Without augmentation the clip layout gives the windows' batch, loss and gradients."""
    cfg, (csrc, clips), (wsrc, windows) = pair
    assert csrc.num_clips == EPISODES * STEPS // G and wsrc.num_clips == wsrc.num_windows == EPISODES * STEPS
    rows = np.array([1, csrc.num_clips - 1])  # clips of two episodes, the second one padded at the end
    cb, wb = _micro(clips.windows_batch(rows)), _micro(windows.windows_batch(_windows_of(csrc, rows)))
    assert CLIP_FRAMES in cb and "frames" not in cb and cb[CLIP_FRAMES].shape[:2] == (2, G + cfg.data.window - 1)
    np.testing.assert_array_equal(clip_windows(cb[CLIP_FRAMES], G, 0, cfg.data.window), wb["frames"])
    for k in ("frame_mask", "state", "actions", "action_mask", "text_tokens"):
        np.testing.assert_array_equal(cb[k], wb[k], err_msg=k)
    assert not wb["frame_mask"].all()  # padded steps were compared
    params = jax.device_get(init_params(training_model_config(cfg), jax.random.key(0)))
    trainable, frozen = split_frozen(params, cfg.train.frozen_encoders)
    assert "vision_encoder" in trainable  # gradients pass through the clip's shared encoding
    loss = sp.make_loss_fn(cfg, _mesh())
    grad = jax.jit(jax.value_and_grad(lambda p, x: loss(p, frozen, x, jax.random.key(1), True), has_aux=True))
    (lc, tc), gc = grad(trainable, cb)
    (lw, tw), gw = grad(trainable, wb)
    for k in tw:
        np.testing.assert_allclose(tc[k], tw[k], rtol=1e-5, err_msg=k)
    assert "image" in tw and float(lw) > 0
    for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(gc), jax.tree.leaves(gw)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6, err_msg=jax.tree_util.keystr(path))


def test_shared_frames_get_the_same_shift(rlds_dir):  # noqa: F811
    """Augmented: the offsets are drawn per clip frame, so a frame has the same pixels in every window holding
    it, and each window is what the window gather gives at its share of the clip's offsets."""
    cfg = _config(rlds_dir, "data.rgb_pad=3", "data.gripper_pad=2")
    csrc, clips = _batches(override(cfg, [f"data.windows_per_clip={G}"]), True)
    _, windows = _batches(cfg, True)
    L = cfg.data.window
    rows, offsets = (np.asarray(x) for x in res.draw(clips.spec, csrc.advance())[:2])
    assert offsets.shape == (2, G + L - 1, 2, 2) and np.ptp(offsets, axis=1).any()  # shifts differ by frame
    got = clip_windows(_micro(clips.windows_batch(rows, offsets))[CLIP_FRAMES], G, 0, L)
    want = _micro(windows.windows_batch(_windows_of(csrc, rows), clip_windows(offsets, G, 0, L)))["frames"]
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(got[0, 1:], got[1, :-1])  # window 0's frame t + 1 is window 1's frame t
    centre = _micro(clips.windows_batch(rows))[CLIP_FRAMES]
    assert (clip_windows(centre, G, 0, L) != got).any()  # the shift was applied


def test_vision_encoder_sees_each_clip_frame_once(pair):
    cfg, (_, clips), (wsrc, windows) = pair
    cb, wb = _micro(clips.windows_batch([0, 5])), _micro(windows.windows_batch(np.arange(8)))
    params = init_params(training_model_config(cfg), jax.random.key(0))
    trainable, frozen = split_frozen(params, cfg.train.frozen_encoders)
    loss = sp.make_loss_fn(cfg, _mesh())
    seen = []

    def record(next_fun, args, kwargs, context):
        if isinstance(context.module, MAEViT) and context.method_name == "__call__":
            seen.append(args[0].shape[0])
        return next_fun(*args, **kwargs)

    for batch in (cb, wb):
        with nn.intercept_methods(record):
            jax.eval_shape(lambda b: loss(trainable, frozen, b, jax.random.key(0), True), batch)
    K = cfg.model.seq_len
    assert seen == [2 * (G + K - 1) * 2, 8 * K * 2]  # clips x (G + K - 1) frames x 2 views, against B x K x 2


def test_one_window_per_clip_is_the_window_batch(pair):
    """G = 1 (the default) keeps the window layout: every window its own clip, drawn as before."""
    _, _, (src, windows) = pair
    assert src.windows_per_clip == 1 and "windows_per_clip" not in src.fingerprint()
    np.testing.assert_array_equal(src.clips, np.arange(src.num_windows))
    spec = windows.spec
    assert spec.clip_ranges == tuple(src.window_ranges)
    batch = _micro(next(windows))
    assert set(batch) == {"frames", "frame_mask", "state", "actions", "action_mask", "text_tokens"}
    assert batch["frames"].shape[:2] == (8, spec.length)


def test_bad_windows_per_clip_is_a_clear_error(rlds_dir):  # noqa: F811
    with pytest.raises(ValueError, match="data.windows_per_clip=0 must be >= 1"):
        DataConfig(windows_per_clip=0)
    cfg = _config(rlds_dir)
    assert any("divisible by train.grad_accum=1 x 1 processes x data.windows_per_clip=3" in p
               for p in config_problems(override(cfg, ["data.windows_per_clip=3"])))
    assert any("data.shift_mode=per_frame" in p
               for p in config_problems(override(cfg, ["data.windows_per_clip=2", "data.shift_mode=per_window"])))
    assert not config_problems(override(cfg, ["data.windows_per_clip=8"]))
    with pytest.raises(ValueError, match="windows_per_clip=3 must be >= 1 and divide the batch of 8"):
        res.open_resident(override(cfg, ["data.windows_per_clip=3"]), "train", 8, 0, 1, 0)
    with pytest.raises(ValueError, match="no episode has data.windows_per_clip=32 windows"):
        res.open_resident(override(cfg, ["data.windows_per_clip=32"]), "train", 32, 0, 1, 0)
    off = override(cfg, ["data.windows_per_clip=2", "data.resident=off"])
    with pytest.raises(TrainError, match="data.windows_per_clip=2 needs the resident data path"):
        open_source(off, "train", 8, 0, 1, 0)


def test_train_on_clips(rlds_dir, tmp_path):  # noqa: F811
    """`seer-jax train` with clips: the fused resident step on the devices, and the host path's batches
    (`GlobalBatches`, checked against the clip contract)."""
    import json

    from seer_jax.train.data import GlobalBatches
    from seer_jax.train.loop import check_config, train

    from test_loop import FAST

    cfg = override(_config(rlds_dir), FAST + ["data.windows_per_clip=2", "train.batch_size=16"])
    with pytest.raises(TrainError, match="micro-batch's 4 clips .* divisible by the 8 devices"):
        check_config(override(cfg, ["train.batch_size=8"]))
    train(cfg, tmp_path / "run", stop_at=2, progress=False, tensorboard=False, tokenizer=tokenize)
    losses = [r["total"] for r in map(json.loads, open(tmp_path / "run" / "metrics.jsonl")) if r["split"] == "train"]
    assert len(losses) == 2 and all(np.isfinite(losses))
    src = _resident(cfg, 16)
    assert src.fingerprint()["windows_per_clip"] == 2
    host = next(GlobalBatches(src, cfg, parallel.make_mesh(), tokenize))
    assert host[CLIP_FRAMES].shape[:3] == (1, 8, 2 + cfg.data.window - 1) and host["state"].shape[:2] == (1, 16)


def test_saved_set_loads_with_its_clips(rlds_dir, tmp_path):  # noqa: F811
    cfg = override(_config(rlds_dir), [f"data.windows_per_clip={G}"])
    src = _resident(cfg, 8)
    from seer_jax.data_specs import loader_spec

    back = res.ResidentSource.load(src.save(str(tmp_path / "set.npz")), loader_spec(cfg), 8, cfg.data.seed,
                                   windows_per_clip=G)
    np.testing.assert_array_equal(back.clips, src.clips)
    assert back.clip_ranges == src.clip_ranges and back.fingerprint() == src.fingerprint()
