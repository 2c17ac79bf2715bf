"""LIBERO HDF5 and CALVIN npz trees in their real layouts -> RLDS -> the loader."""

import h5py
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from data_pipelines.convert_calvin import convert_calvin, play_segments
from data_pipelines.convert_libero import convert_libero, instruction_from_filename
from data_pipelines.errors import DataError
from data_pipelines.loader import from_directory
from data_pipelines.source_tfds import TfdsSource
from seer_jax.data_specs import loader_spec
from rlds_fixtures import colour, write_calvin_tree, write_libero_hdf5


def test_instruction_from_filename():
    assert instruction_from_filename("/x/LIVING_ROOM_SCENE2_put_both_the_soup_in_the_basket_demo.hdf5") == \
        "put both the soup in the basket"
    assert instruction_from_filename("pick_up_the_ketchup_demo.hdf5") == "pick up the ketchup"


@pytest.fixture(scope="module")
def libero(tmp_path_factory):
    root = tmp_path_factory.mktemp("libero")
    files = write_libero_hdf5(str(root / "libero_10"))
    out = str(root / "rlds")
    return files, convert_libero(str(root / "libero_10"), out, progress=False), out, root


def test_libero_conversion_values(libero):
    files, path, _, _ = libero
    src = TfdsSource(path, image_size=16)
    assert src.name == "libero_10" and src.spec.name == "libero" and len(src) == 4
    trajs = [i.trajectory for i in src.read(src.positions)]
    t = trajs[2]  # second file (sorted: KITCHEN_... first), demo_0
    with h5py.File(sorted(files)[1]) as f:
        ee = f["data/demo_0/obs/ee_states"][:]
        act = f["data/demo_0/actions"][:]
        fingers = f["data/demo_0/obs/gripper_states"][:]
    np.testing.assert_allclose(t.state[:, :3], ee[:, :3], atol=1e-6)
    np.testing.assert_allclose(Rotation.from_euler("xyz", t.state[:, 3:6]).as_matrix(),
                               Rotation.from_rotvec(ee[:, 3:6]).as_matrix(), atol=1e-5)  # true Euler
    np.testing.assert_allclose(t.action[:, 6], -act[:, 6])  # LIBERO -1 open -> internal +1 open
    np.testing.assert_allclose(t.state[:, 6], np.r_[-act[0, 6], -act[:-1, 6]])
    np.testing.assert_allclose(t.fingers, fingers, atol=1e-6)
    assert t.language[0, 0] == "pick up the ketchup and place it in the basket"
    assert trajs[0].language[0, 0] == "turn on the stove and put the moka pot on it"
    np.testing.assert_allclose(t.primary[5].reshape(-1, 3).mean(0), colour(10, 5), atol=3)


def test_libero_reference_orientation_and_loader(libero, tiny):
    files, _, out, root = libero
    ref = convert_libero(str(root / "libero_10"), out, name="libero_10_ref", reference_orientation=True,
                         progress=False)
    t = next(TfdsSource(ref, image_size=16).read([0])).trajectory
    with h5py.File(sorted(files)[0]) as f:
        ee = f["data/demo_0/obs/ee_states"][:]
    # the reference reads the axis-angle values as Euler (round-tripped to the principal range)
    np.testing.assert_allclose(Rotation.from_euler("xyz", t.state[:, 3:6]).as_matrix(),
                               Rotation.from_euler("xyz", ee[:, 3:6]).as_matrix(), atol=1e-5)
    from dataclasses import replace
    cfg = tiny()
    cfg = replace(cfg, model=replace(cfg.model, gripper_width=True))
    it = from_directory(f"{out}/libero_10", loader_spec(cfg), batch_size=4, process_index=0, process_count=1)
    b = next(it)
    assert b["state"].shape == (4, 7, 8)  # xyz, Euler, two fingers
    assert set(np.unique(b["actions"][..., 6])) <= {0.0, 1.0}
    it.close()


def test_libero_bad_demo_is_named(tmp_path):
    write_libero_hdf5(str(tmp_path / "bad"), files=("KITCHEN_SCENE1_open_it",), demos=1)
    with h5py.File(tmp_path / "bad" / "KITCHEN_SCENE1_open_it_demo.hdf5", "a") as f:
        del f["data/demo_0/obs/ee_states"]
    with pytest.raises(DataError, match=r"dataset 'KITCHEN_SCENE1_open_it_demo.hdf5' episode /data/demo_0 key "
                                        r"obs/ee_states: missing"):
        convert_libero(str(tmp_path / "bad"), str(tmp_path / "out"), progress=False)


def test_play_segments_are_the_frames_outside_annotations():
    rec = np.array([[0, 29], [40, 49]])
    lang = [(2, 9), (12, 20), (15, 22), (40, 49)]
    assert play_segments(rec, lang, "outside") == [(0, 1), (10, 11), (23, 29)]
    assert play_segments(rec, lang, "all") == [(0, 29), (40, 49)]
    assert play_segments(rec, lang, "none") == []


def test_calvin_conversion(tmp_path, tiny):
    root = write_calvin_tree(str(tmp_path / "training"))
    lang_dir, play_dir = convert_calvin(root, str(tmp_path / "rlds"), progress=False)
    src = TfdsSource(lang_dir, image_size=16)
    assert src.name == "calvin" and src.spec.name == "calvin" and len(src) == 2
    t0, t1 = (i.trajectory for i in src.read([0, 1]))
    assert t0.step.tolist() == list(range(2, 10)) and t1.step.tolist() == list(range(12, 21))
    assert t1.language[0, 0] == "instruction 1"
    z = np.load(f"{root}/episode_{14:07d}.npz")
    np.testing.assert_allclose(t1.state[2, :6], z["robot_obs"][:6], atol=1e-6)
    assert t1.state[2, 6] == (1.0 if z["robot_obs"][14] > 0 else -1.0)
    np.testing.assert_allclose(t1.action[2], z["rel_actions"], atol=1e-6)
    np.testing.assert_allclose(t1.primary[2].reshape(-1, 3).mean(0), colour(0, 14), atol=3)
    play = TfdsSource(play_dir, image_size=16)
    assert play.name == "calvin_play" and len(play) == 3
    steps = [i.trajectory.step.tolist() for i in play.read(play.positions)]
    assert steps == [[0, 1], [10, 11], list(range(21, 30))]
    it = from_directory(play_dir, loader_spec(tiny(language="no lang")), batch_size=4, process_index=0, process_count=1)
    assert next(it)["instruction"].tolist() == ["no lang"] * 4
    it.close()


def test_calvin_missing_frame_is_named(tmp_path):
    root = write_calvin_tree(str(tmp_path / "training"), num_frames=30)
    import os
    os.remove(f"{root}/episode_{5:07d}.npz")
    with pytest.raises(DataError, match=r"dataset 'calvin' episode frame 5: .*episode_0000005.npz does not exist"):
        convert_calvin(root, str(tmp_path / "rlds"), play="none", progress=False)
