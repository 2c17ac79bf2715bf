"""`seer-jax data convert-libero HDF5_DIR OUT`: LIBERO demonstration files -> RLDS (the `libero` spec).

Input: the LIBERO layout (reference section 5.2), one `<SCENE>_<task>_demo.hdf5` per task holding
`data/demo_<i>/obs/{agentview_rgb, eye_in_hand_rgb, joint_states, ee_states, gripper_states}` and
`data/demo_<i>/actions`. The instruction comes from the file name: the part after `SCENE<k>_` (the whole
stem when there is no scene prefix) and before `_demo`, lower-cased, underscores -> spaces.

Output steps: observation/{image, wrist_image} (JPEG, as stored: not flipped), ee_pos (3), ee_euler (3),
ee_states (6, raw), gripper_states (2), joint_states (7); action (7, raw); language_instruction.
`ee_states[3:6]` is axis-angle (LIBERO's `quat2axisangle`). By default `ee_euler` holds the true
extrinsic-xyz Euler angles of that rotation, which is what the evaluation computes from the quaternion;
`reference_orientation=True` stores the reference's reading instead (the axis-angle values taken as Euler
and round-tripped through from_euler/as_euler). Episode metadata: file, demo, task, orientation.
"""

from __future__ import annotations

import os
import re
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from tqdm import tqdm

from data_pipelines.errors import DataError
from data_pipelines.images import encode_jpeg
from data_pipelines.rotations import axis_angle_to_euler, euler_round_trip
from data_pipelines.tf_setup import tfds
from data_pipelines.writer import rlds_features, write_rlds

OBS_KEYS = {"agentview_rgb": None, "eye_in_hand_rgb": None, "joint_states": 7, "ee_states": 6,
            "gripper_states": 2}


def instruction_from_filename(path: str) -> str:
    stem = os.path.basename(path)
    stem = stem[:-len(".hdf5")] if stem.endswith(".hdf5") else stem
    stem = stem[:-len("_demo")] if stem.endswith("_demo") else stem
    m = re.search(r"SCENE\d+_(.*)$", stem)
    return (m.group(1) if m else stem).lower().replace("_", " ").strip()


def libero_features(image_size: int = 128):
    F = tfds.features
    img = F.Image(shape=(image_size, image_size, 3), dtype=np.uint8, encoding_format="jpeg")
    vec = lambda n: F.Tensor(shape=(n,), dtype=np.float32)  # noqa: E731
    step = {"observation": F.FeaturesDict({"image": img, "wrist_image": img, "ee_pos": vec(3), "ee_euler": vec(3),
                                           "ee_states": vec(6), "gripper_states": vec(2), "joint_states": vec(7)}),
            "action": vec(7), "language_instruction": F.Text()}
    meta = {"file": F.Text(), "demo": F.Text(), "task": F.Text(), "orientation": F.Text()}
    return rlds_features(step, meta)


def _demo_keys(group) -> list[str]:
    def index(k):
        m = re.search(r"(\d+)$", k)
        return (int(m.group(1)) if m else -1, k)
    return sorted(group.keys(), key=index)


def read_demo(path: str, demo) -> dict:
    """The arrays of one demo, checked: names the file, demo and key on a problem."""
    name = os.path.basename(path)
    if "obs" not in demo or "actions" not in demo:
        raise DataError(name, demo.name, "obs" if "obs" not in demo else "actions", "missing")
    out = {}
    for key, dim in OBS_KEYS.items():
        if key not in demo["obs"]:
            raise DataError(name, demo.name, f"obs/{key}", f"missing; the demo has {sorted(demo['obs'].keys())}")
        arr = np.asarray(demo["obs"][key])
        if dim is None and (arr.ndim != 4 or arr.shape[-1] != 3 or arr.dtype != np.uint8):
            raise DataError(name, demo.name, f"obs/{key}", f"expected uint8 (T, H, W, 3), got {arr.dtype} {arr.shape}")
        if dim is not None and (arr.ndim != 2 or arr.shape[1] != dim):
            raise DataError(name, demo.name, f"obs/{key}", f"expected shape (T, {dim}), got {arr.shape}")
        out[key] = arr
    out["actions"] = np.asarray(demo["actions"])
    if out["actions"].ndim != 2 or out["actions"].shape[1] != 7:
        raise DataError(name, demo.name, "actions", f"expected shape (T, 7), got {out['actions'].shape}")
    if out["eye_in_hand_rgb"].shape[1:] != out["agentview_rgb"].shape[1:]:
        raise DataError(name, demo.name, "obs/eye_in_hand_rgb", f"shape {out['eye_in_hand_rgb'].shape[1:]} differs "
                        f"from agentview_rgb {out['agentview_rgb'].shape[1:]}")
    t = len(out["actions"])
    if t == 0:
        raise DataError(name, demo.name, "actions", "empty demo")
    for key, arr in out.items():
        if len(arr) != t:
            raise DataError(name, demo.name, key, f"has {len(arr)} steps, actions have {t}")
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            raise DataError(name, demo.name, key, "contains NaN or inf")
    return out


def _episode(path: str, demo_name: str, arrays: dict, language: str, reference: bool, pool) -> dict:
    ee = arrays["ee_states"].astype(np.float64)
    euler = euler_round_trip(ee[:, 3:6]) if reference else axis_angle_to_euler(ee[:, 3:6])
    images = list(arrays["agentview_rgb"]) + list(arrays["eye_in_hand_rgb"])
    encoded = list(pool.map(encode_jpeg, images))
    t = len(arrays["actions"])
    f32 = lambda x: np.asarray(x, np.float32)  # noqa: E731
    steps = [{
        "observation": {"image": encoded[i], "wrist_image": encoded[t + i], "ee_pos": f32(ee[i, :3]),
                        "ee_euler": f32(euler[i]), "ee_states": f32(ee[i]),
                        "gripper_states": f32(arrays["gripper_states"][i]),
                        "joint_states": f32(arrays["joint_states"][i])},
        "action": f32(arrays["actions"][i]), "language_instruction": language,
        "is_first": i == 0, "is_last": i == t - 1, "is_terminal": i == t - 1,
    } for i in range(t)]
    return {"steps": steps, "episode_metadata": {"file": os.path.basename(path), "demo": demo_name,
                                                 "task": language,
                                                 "orientation": "reference" if reference else "euler"}}


def convert_libero(hdf5_dir: str, out_dir: str, name: str | None = None, reference_orientation: bool = False,
                   overwrite: bool = False, progress: bool = True, workers: int | None = None) -> str:
    """Convert every `*_demo.hdf5` in `hdf5_dir`; returns the builder directory."""
    import h5py

    files = sorted(os.path.join(hdf5_dir, f) for f in os.listdir(hdf5_dir) if f.endswith(".hdf5"))
    if not files:
        raise FileNotFoundError(f"no .hdf5 files in {hdf5_dir} (expected LIBERO's <SCENE>_<task>_demo.hdf5)")
    name = name or re.sub(r"[^a-z0-9_]+", "_", os.path.basename(os.path.normpath(hdf5_dir)).lower())
    sizes = set()
    demos = []
    for path in files:
        with h5py.File(path, "r") as f:
            if "data" not in f:
                raise DataError(os.path.basename(path), None, "data", "missing (not a LIBERO demo file)")
            for k in _demo_keys(f["data"]):
                demos.append((path, k))
                sizes.add(tuple(f["data"][k]["obs"]["agentview_rgb"].shape[1:3]) if "obs" in f["data"][k]
                          and "agentview_rgb" in f["data"][k]["obs"] else None)
    sizes.discard(None)
    if len(sizes) > 1 or any(h != w for h, w in sizes):
        raise DataError(name, None, "obs/agentview_rgb", f"images must be square and of one size, got {sorted(sizes)}")
    size = sizes.pop() if sizes else (128, 128)

    def episodes(pool):
        for path, k in tqdm(demos, desc=f"convert {name}", unit="demo", disable=not progress):
            with h5py.File(path, "r") as f:
                arrays = read_demo(path, f["data"][k])
            yield _episode(path, k, arrays, instruction_from_filename(path), reference_orientation, pool)

    with ThreadPoolExecutor(workers) as pool:
        return write_rlds(out_dir, name, libero_features(size[0]), episodes(pool), overwrite=overwrite,
                          description=f"LIBERO demos from {hdf5_dir} ({len(files)} files, {len(demos)} demos), "
                                      f"orientation={'reference' if reference_orientation else 'euler'}")
