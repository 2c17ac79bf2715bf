"""The one image preprocessing (`seer_contract.images`): its integer weights are a partition of unity, its
three appliers (numpy, the TensorFlow reader's, the JAX policy step's) give the same pixels bit for bit, it
stays close to PIL's bicubic, and a rendered playtable frame becomes the same model input through the
training loader and through the policy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

from seer_contract.images import ONE, frame_weights, resize, resize_weights, resized_shape
from seer_jax.model.seer import clip_normalize
from seer_jax.policy.images import preprocess_images

# (H, W, S): DROID's camera, already square, a large camera, a square downscale, a frame already S x S,
# and an upscale.
SHAPES = [(180, 320, 224), (256, 256, 224), (480, 640, 224), (128, 128, 64), (64, 64, 64), (20, 28, 32)]


def _smooth(rng, h, w):
    """A smooth (H, W, 3) uint8 image: bilinear upsampling of a coarse random grid."""
    coarse = rng.uniform(0, 255, (h // 16 + 2, w // 16 + 2, 3)).astype(np.float32)
    return np.asarray(jax.image.resize(coarse, (h, w, 3), "linear")).clip(0, 255).astype(np.uint8)


def _tf_resize_batch(frames: np.ndarray, size: int) -> np.ndarray:
    """`tf_resize` per frame inside a tf.function, as the TFDS reader maps it over an episode's frames."""
    from data_pipelines.images import tf_resize
    from data_pipelines.tf_setup import tf

    spec = tf.TensorSpec((size, size, 3), tf.uint8)
    fn = tf.function(lambda x: tf.map_fn(lambda f: tf_resize(f, size), x, fn_output_signature=spec))
    return fn(tf.constant(frames)).numpy()


_model_input = jax.jit(clip_normalize)  # what training feeds the model from a batch's uint8 frames
_policy_input = jax.jit(preprocess_images, static_argnums=1)


@pytest.mark.parametrize("n_in, n_out", [(480, 224), (320, 398), (180, 224), (128, 64), (7, 3), (3, 7), (1, 4)])
def test_weights_are_a_partition_of_unity(n_in, n_out):
    w = resize_weights(n_in, n_out)
    assert w.shape == (n_out, n_in) and w.dtype == np.int32
    assert (w.sum(axis=1) == ONE).all()
    assert 255 * np.abs(w).sum(axis=1).max() < 2 ** 24  # float32 sums of integer levels stay exact
    np.testing.assert_array_equal(resize_weights(n_in, n_in), ONE * np.eye(n_in, dtype=np.int32))


@pytest.mark.parametrize("level", [0, 1, 97, 254, 255])
def test_a_constant_image_stays_that_constant(level):
    for h, w, s in SHAPES:
        out = resize(np.full((h, w, 3), level, np.uint8), s)
        assert out.shape == (s, s, 3) and (out == level).all(), (h, w, s)


def test_frame_weights_fold_in_the_centre_crop():
    rows, cols = frame_weights(180, 320, 224)
    nh, nw = resized_shape(180, 320, 224)
    assert (nh, nw) == (224, 398) and rows.shape == (224, 180) and cols.shape == (224, 320)
    np.testing.assert_array_equal(cols, resize_weights(320, 398)[87:87 + 224])
    with pytest.raises(ValueError, match="read-only"):
        rows[0, 0] = 0


@pytest.mark.parametrize("h, w, s", SHAPES)
def test_numpy_tensorflow_and_jax_give_the_same_pixels(h, w, s):
    rng = np.random.default_rng(h * w + s)
    frames = rng.integers(0, 256, (2, h, w, 3), dtype=np.uint8)
    want = resize(frames, s)
    assert want.shape == (2, s, s, 3) and want.dtype == np.uint8
    np.testing.assert_array_equal(_tf_resize_batch(frames, s), want)
    np.testing.assert_array_equal(np.asarray(_policy_input(jnp.asarray(frames), s)),
                                  np.asarray(_model_input(jnp.asarray(want))))
    if (h, w) == (s, s):
        assert resize(frames, s) is frames  # a frame already S x S is used as it is


@pytest.mark.parametrize("h, w, s", [shape for shape in SHAPES if shape[:2] != shape[2:] * 2])
def test_close_to_pil_bicubic_on_smooth_images(h, w, s):
    img = _smooth(np.random.default_rng(s), h, w)
    nh, nw = resized_shape(h, w, s)
    top, left = int(round((nh - s) / 2.0)), int(round((nw - s) / 2.0))
    pil = np.asarray(Image.fromarray(img).resize((nw, nh), Image.BICUBIC))[top:top + s, left:left + s]
    diff = np.abs(resize(img, s).astype(int) - pil)
    assert diff.max() <= 2 and diff.mean() < 0.5, (diff.max(), diff.mean())


def _rendered_cameras():
    """Two steps of playtable frames at camera sizes other than the model's: a (96, 128) static view and a
    (128, 96) wrist view, cut from 128 x 128 renders of the home scene."""
    pytest.importorskip("mujoco")
    import mujoco

    from seer_jax.envs.env import get_env
    from seer_jax.envs.render import RendererUnavailable, make_renderer

    env = get_env("A")
    d = mujoco.MjData(env.model)
    mujoco.mj_forward(env.model, d)
    try:
        renderer = make_renderer(env, 128, 1, "auto")
    except RendererUnavailable as e:
        pytest.skip(str(e))
    static, wrist = renderer.render_arrays(d.qpos[None].astype(np.float32), d.mocap_pos[None].astype(np.float32))
    assert static[0].std() > 10 and wrist[0].std() > 10
    return (np.stack([static[0, 0:96], static[0, 32:128]]),  # (T, 96, 128, 3)
            np.stack([wrist[0, :, 0:96], wrist[0, :, 32:128]]))  # (T, 128, 96, 3)


def _write_playtable(root, static, wrist) -> str:
    """An RLDS set in the playtable schema with these camera frames (PNG: the stored frames are the raw ones)."""
    from data_pipelines.tf_setup import tfds
    from data_pipelines.writer import rlds_features, write_rlds

    F = tfds.features
    features = rlds_features({
        "observation": F.FeaturesDict({
            "rgb_static": F.Image(shape=static.shape[1:], dtype=np.uint8, encoding_format="png"),
            "rgb_gripper": F.Image(shape=wrist.shape[1:], dtype=np.uint8, encoding_format="png"),
            "robot_obs": F.Tensor(shape=(7,), dtype=np.float32)}),
        "action": F.Tensor(shape=(7,), dtype=np.float32), "language_instruction": F.Text()})
    n = len(static)
    steps = [{"observation": {"rgb_static": static[t], "rgb_gripper": wrist[t], "robot_obs": np.zeros(7, np.float32)},
              "action": np.zeros(7, np.float32), "language_instruction": "open the drawer",
              "is_first": t == 0, "is_last": t == n - 1, "is_terminal": t == n - 1} for t in range(n)]
    return write_rlds(root, "playtable_cameras", features, [{"steps": steps}])


def test_rendered_frames_are_the_same_model_input_in_training_and_in_the_policy(tmp_path, monkeypatch):
    """Frames larger than S and not square, read by the TFDS source (training), and the same raw frames given
    to a `Policy` step (inference): the model inputs are equal bit for bit."""
    from data_pipelines.source_tfds import TfdsSource
    from seer_jax.config import get_preset
    from seer_jax.losses import model_inputs
    from seer_jax.model.seer import init_params
    from seer_jax.policy import Policy, step as step_module

    cfg = get_preset("tiny")
    s = cfg.model.image_size
    static, wrist = _rendered_cameras()
    src = TfdsSource(_write_playtable(tmp_path, static, wrist), image_size=s)
    (item,) = list(src.read([0]))
    traj = item.trajectory
    assert traj.primary.shape == traj.wrist.shape == (2, s, s, 3)
    np.testing.assert_array_equal(traj.primary, resize(static, s))
    np.testing.assert_array_equal(traj.wrist, resize(wrist, s))
    frames = np.stack([traj.primary, traj.wrist], axis=1)[None]  # (1, T, 2, S, S, 3), a batch's layout
    state = np.zeros((2, cfg.model.state_dim), np.float32)
    training, _ = jax.jit(lambda b: model_inputs(b, cfg.model))({"frames": frames, "state": state[None]})

    seen = {}
    preprocess = step_module.preprocess_images

    def recorded(images, size):  # the policy's preprocessing, its result copied out of the compiled step
        out = preprocess(images, size)
        jax.debug.callback(lambda x, shape=images.shape[1:3]: seen.setdefault(shape, np.asarray(x)), out)
        return out

    monkeypatch.setattr(step_module, "preprocess_images", recorded)
    e = cfg.model.text_embed_dim
    policy = Policy.from_params(init_params(cfg.model, jax.random.key(0)), cfg, num_worlds=2, tokenizer=None,
                                instruction_features={"open the drawer": np.ones(e, np.float32)},
                                ensembling_temp=0.0123)  # a step of its own, not shared with other tests
    policy.step({"rgb_static": static, "rgb_gripper": wrist, "state": state, "instruction": ["open the drawer"] * 2})
    jax.effects_barrier()
    np.testing.assert_array_equal(seen[(96, 128)], np.asarray(training[0, :, 0]))
    np.testing.assert_array_equal(seen[(128, 96)], np.asarray(training[0, :, 1]))
