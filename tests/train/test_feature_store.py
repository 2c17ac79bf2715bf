"""Frozen-feature data: `seer-jax data precompute-features` stores what the pixel path would compute, and
training from the store matches training from pixels."""

import json

import jax
import numpy as np
import pytest

from seer_jax import parallel
from seer_jax.cli import main
from seer_jax.config import get_preset, override
from seer_contract.batch import FORESIGHT as FORESIGHT_KEY
from seer_jax.model.seer import Seer, clip_normalize, init_params, split_frozen
from seer_jax.train.loop import TrainError, train
from seer_jax.train.step import make_loss_fn

from test_loop import FAST

tfds_source = pytest.importorskip("data_pipelines.source_tfds")
from data_pipelines.feature_store import FeatureStore, FeatureStoreError, encoder_fingerprint  # noqa: E402
from data_pipelines.loader import make_iterator  # noqa: E402
from seer_jax.data_specs import encoder_config, loader_spec

NO_SHIFT = ["data.rgb_pad=0", "data.gripper_pad=0"]  # frozen-feature mode trains without pixel augmentation


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A tiny RLDS set (40 px views, resized to the model's 32) and its float16 feature store, via the CLI."""
    from seer_jax.envs.synthetic import write_synthetic

    root = tmp_path_factory.mktemp("features")
    rlds = write_synthetic(str(root / "rlds"), num_episodes=4, num_steps=12, image_size=40)
    features = str(root / "features")
    assert main(["data", "precompute-features", "--config", "tiny", *NO_SHIFT, "--data", rlds, "--out", features,
                 "--batch-size", "8"]) == 0
    pixels = override(get_preset("tiny"), [f"data.datasets={rlds}", *NO_SHIFT])
    return {"rlds": rlds, "features": features, "pixels": pixels,
            "feature_cfg": override(pixels, [f"data.features_dir={features}"])}


def _encode(cfg, images):
    """Seer.vision_features of uint8 frames (..., 2, S, S, 3) with the training run's (train.seed) MAE."""
    params = init_params(cfg.model, jax.random.key(cfg.train.seed))
    lead = images.shape[:-4]
    flat = clip_normalize(images.reshape(-1, 1, *images.shape[-4:]))
    feats = jax.jit(lambda p, x: Seer(cfg.model).apply({"params": p}, x, method=Seer.vision_features))(params, flat)
    return np.asarray(feats).reshape(*lead, *feats.shape[2:])


def test_stored_features_are_the_encoders(data):
    cfg = data["pixels"]
    store = FeatureStore(data["features"], "synthetic_playtable")
    params = init_params(cfg.model, jax.random.key(cfg.train.seed))
    assert store.meta["dtype"] == "float16" and store.meta["encoder"]["vision_dtype"] == cfg.model.vision_dtype
    assert store.meta["encoder_fingerprint"] == encoder_fingerprint(jax.device_get(params["vision_encoder"]))
    source = tfds_source.TfdsSource(data["rlds"], image_size=32)  # the pixel path's frames, unshifted
    items = list(source.read(source.positions))
    assert len(items) == 4 and sorted(store.meta["episodes"]) == sorted(source.index.key(i.pos) for i in items)
    for item in items:
        feats, frames = store.load(source.index.key(item.pos))
        np.testing.assert_array_equal(frames[:, 0], item.trajectory.primary)
        np.testing.assert_array_equal(frames[:, 1], item.trajectory.wrist)
        assert feats.dtype == np.float16 and feats.shape == (12, 2, 17, 32)
        np.testing.assert_allclose(feats.astype(np.float32), _encode(cfg, frames), rtol=1e-2, atol=1e-2)


def test_feature_windows_are_the_pixel_windows(data):
    kw = dict(batch_size=4, process_index=0, process_count=1, seed=3, num_workers=2)
    m, n = data["pixels"].model, data["pixels"].data.future_steps
    pix, feat = make_iterator(loader_spec(data["pixels"]), **kw), make_iterator(loader_spec(data["feature_cfg"]), **kw)
    try:
        for _ in range(3):  # the same windows in the same order
            a, b = next(pix), next(feat)
            assert "frames" not in b and b["vision_features"].dtype == np.float16
            np.testing.assert_array_equal(b[FORESIGHT_KEY], a["frames"][:, n:n + m.supervised_steps])
            for key in ("frame_mask", "state", "actions", "action_mask", "instruction"):
                np.testing.assert_array_equal(a[key], b[key], err_msg=key)
            np.testing.assert_allclose(b["vision_features"].astype(np.float32),
                                       _encode(data["pixels"], a["frames"][:, :m.seq_len]), rtol=1e-2, atol=1e-2)
        assert feat.metadata["datasets"][0]["feature_store"]["dtype"] == "float16"
    finally:
        pix.close()
        feat.close()
    # the train step's loss on the last pair: the same up to the features' float16 rounding
    cfg = override(data["pixels"], ["train.precision=fp32"])
    trainable, frozen = split_frozen(init_params(cfg.model, jax.random.key(cfg.train.seed)))
    loss = jax.jit(make_loss_fn(cfg, parallel.make_mesh(devices=jax.devices()[:1])), static_argnums=4)
    tokens = {"text_tokens": np.zeros((4, 77), np.int32)}
    terms = [loss(trainable, frozen, {**{k: v for k, v in x.items() if k != "instruction"}, **tokens},
                  jax.random.key(0), False)[1] for x in (a, b)]
    for term in ("total", "arm", "gripper", "image"):
        assert float(terms[1][term]) == pytest.approx(float(terms[0][term]), rel=1e-4), term


def test_pixel_augmentation_is_refused(data, tmp_path):
    shifted = override(data["feature_cfg"], ["data.rgb_pad=2"])
    with pytest.raises(ValueError, match="random-shifted.*data.rgb_pad=2"):
        make_iterator(loader_spec(shifted), batch_size=4, process_index=0, process_count=1)
    with pytest.raises(TrainError, match="without pixel augmentation"):
        train(override(shifted, FAST), tmp_path / "run", stop_at=1, progress=False, tensorboard=False)
    val = make_iterator(loader_spec(shifted), batch_size=4, process_index=0, process_count=1,
                        augment=False)  # validation
    assert next(val)["foresight_frames"].shape[-3:] == (32, 32, 3)  # stored frames, never padded
    val.close()


def test_a_store_of_another_encoder_is_refused(data, tmp_path):
    other = override(data["feature_cfg"], FAST + ["train.seed=7"])  # another random MAE
    with pytest.raises(TrainError, match="another encoder.*MAE weights"):
        train(other, tmp_path / "run", stop_at=1, progress=False, tensorboard=False)
    told = override(other, ["data.features_check_encoder=false"])
    assert train(told, tmp_path / "told", stop_at=0, progress=False, tensorboard=False)["step"] == 0
    with pytest.raises(SystemExit, match="another kind.*overwrite"):  # nor extended by another encoder
        main(["data", "precompute-features", "--config", "tiny", "train.seed=7", "--data", data["rlds"],
              "--out", data["features"]])
    with pytest.raises(FeatureStoreError, match="no feature store"):
        make_iterator(loader_spec(override(data["feature_cfg"], [f"data.features_dir={tmp_path}"])), batch_size=4,
                      process_index=0, process_count=1)


def _metrics(run, split):
    return {r["step"]: r for r in map(json.loads, open(run / "metrics.jsonl")) if r["split"] == split}


@pytest.mark.slow  # compiles the 8-device train and eval steps for pixels and features
def test_two_steps_from_features_match_pixels(data, tmp_path):
    kw = dict(stop_at=2, progress=False, tensorboard=False, val_split="train", eval_batches=1)
    extra = FAST + ["train.eval_every=2"]  # the validation loss and the foresight panel at step 2
    # the pixel run reads the loader, as the feature run does (a resident copy samples other windows)
    train(override(data["pixels"], extra + ["data.resident=off"]), tmp_path / "pixels", **kw)
    train(override(data["feature_cfg"], extra), tmp_path / "features", **kw)
    for split, steps in (("train", [1, 2]), ("val", [2])):
        a, b = _metrics(tmp_path / "pixels", split), _metrics(tmp_path / "features", split)
        assert sorted(a) == sorted(b) == steps
        for step in steps:
            for term in ("total", "arm", "gripper", "image"):
                assert b[step][term] == pytest.approx(a[step][term], rel=1e-4), (split, step, term)


def test_the_encoder_check_reads_the_mae_options_and_older_stores(data, tmp_path):
    import shutil
    from pathlib import Path

    written = next(p for p in Path(data["features"]).iterdir() if (p / "features.json").exists())
    store = FeatureStore(data["features"], written.name)
    model = get_preset("tiny").model
    fingerprint = store.meta["encoder_fingerprint"]
    store.check_encoder(encoder_config(model), fingerprint)  # the encoder that wrote it
    for field in ("model.vision_gelu=tanh", "model.vision_fp8=true"):
        with pytest.raises(FeatureStoreError, match=f"{field.split('=')[0]}: store"):
            store.check_encoder(encoder_config(override(get_preset("tiny"), [field]).model), fingerprint)
    # a store written before these fields were recorded had their defaults
    old = tmp_path / written.name
    shutil.copytree(written, old)
    meta = json.loads((old / "features.json").read_text())
    for k in ("vision_gelu", "vision_fp8"):
        meta["encoder"].pop(k)
    (old / "features.json").write_text(json.dumps(meta))
    older = FeatureStore(str(tmp_path), written.name)
    older.check_encoder(encoder_config(model), fingerprint)
    with pytest.raises(FeatureStoreError, match="model.vision_gelu: store 'exact', model 'tanh'"):
        older.check_encoder(encoder_config(override(get_preset("tiny"), ["model.vision_gelu=tanh"]).model), fingerprint)
