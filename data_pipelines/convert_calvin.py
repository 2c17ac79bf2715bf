"""`seer-jax data convert-calvin DIR OUT`: a CALVIN split folder -> RLDS (the `calvin` spec).

Input (reference section 5.1): `DIR/episode_XXXXXXX.npz` per frame (rgb_static 200x200, rgb_gripper 84x84,
robot_obs 15, rel_actions 7, actions 7, scene_obs 24), `DIR/ep_start_end_ids.npy` (the contiguous
recordings, [start, end] inclusive) and `DIR/lang_annotations/auto_lang_ann.npy` (a pickled dict:
info.indx = [(start, end)] inclusive, language.ann, language.task).

Output, two builders under OUT:
  `<name>`       one episode per language annotation (frames start..end, its instruction): fine-tuning
  `<name>_play`  language-free play segments (instruction ""): pretraining. `play="outside"` (default)
                 keeps the maximal runs of frames of each recording that no annotation covers, the
                 reference's `except_lang_idx` idea; `play="all"` the whole recordings; `play="none"` skips
                 it; `except_lang_idx=PATH` takes the segments from an (N, 2) [start, end] file instead.
Steps: observation/{rgb_static, rgb_gripper} (JPEG), robot_obs, scene_obs; action = rel_actions;
action_abs = actions; frame_id; language_instruction. Episode metadata: frame_start, frame_end, task,
annotation (index into auto_lang_ann, -1 for play).
"""

from __future__ import annotations

import os
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from tqdm import tqdm

from data_pipelines.errors import DataError
from data_pipelines.images import encode_jpeg
from data_pipelines.tf_setup import tfds
from data_pipelines.writer import rlds_features, write_rlds

FRAME_KEYS = {"rgb_static": None, "rgb_gripper": None, "robot_obs": (15,), "scene_obs": (24,),
              "rel_actions": (7,), "actions": (7,)}  # image sizes are taken from the data (200x200, 84x84)
PLAY_MODES = ("outside", "all", "none")


def calvin_features(static: tuple = (200, 200, 3), gripper: tuple = (84, 84, 3), scene_dim: int = 24):
    F = tfds.features
    vec = lambda n: F.Tensor(shape=(n,), dtype=np.float32)  # noqa: E731
    step = {"observation": F.FeaturesDict({
                "rgb_static": F.Image(shape=static, dtype=np.uint8, encoding_format="jpeg"),
                "rgb_gripper": F.Image(shape=gripper, dtype=np.uint8, encoding_format="jpeg"),
                "robot_obs": vec(15), "scene_obs": vec(scene_dim)}),
            "action": vec(7), "action_abs": vec(7), "frame_id": F.Scalar(dtype=np.int64),
            "language_instruction": F.Text()}
    meta = {"frame_start": F.Scalar(dtype=np.int64), "frame_end": F.Scalar(dtype=np.int64), "task": F.Text(),
            "annotation": F.Scalar(dtype=np.int64)}
    return rlds_features(step, meta)


class FrameReader:
    """Loads and checks `episode_XXXXXXX.npz` frames, keeping the most recent ones (segments overlap)."""

    def __init__(self, root: str, dataset: str, keep: int = 256):
        self.root, self.dataset, self.keep = root, dataset, keep
        self.cache: OrderedDict[int, dict] = OrderedDict()

    def __call__(self, i: int) -> dict:
        if i in self.cache:
            self.cache.move_to_end(i)
            return self.cache[i]
        path = os.path.join(self.root, f"episode_{i:07d}.npz")
        if not os.path.exists(path):
            raise DataError(self.dataset, f"frame {i}", None, f"{path} does not exist")
        with np.load(path, allow_pickle=False) as z:
            frame = {}
            for key, shape in FRAME_KEYS.items():
                if key not in z:
                    raise DataError(self.dataset, f"frame {i}", key, f"missing from {path}; it has {sorted(z.files)}")
                arr = z[key]
                if key.startswith("rgb"):
                    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[-1] != 3:
                        raise DataError(self.dataset, f"frame {i}", key, f"expected uint8 (H, W, 3), got "
                                        f"{arr.dtype} {arr.shape} in {path}")
                else:
                    if arr.ndim != 1 or (key != "scene_obs" and arr.shape != shape):
                        raise DataError(self.dataset, f"frame {i}", key, f"expected shape {shape}, got "
                                        f"{arr.shape} in {path}")
                    if not np.isfinite(arr).all():
                        raise DataError(self.dataset, f"frame {i}", key, f"non-finite values in {path}")
                frame[key] = arr
        self.cache[i] = frame
        if len(self.cache) > self.keep:
            self.cache.popitem(last=False)
        return frame


def load_annotations(root: str, dataset: str) -> tuple[list[tuple[int, int]], list[str], list[str]]:
    path = os.path.join(root, "lang_annotations", "auto_lang_ann.npy")
    if not os.path.exists(path):
        raise DataError(dataset, None, "lang_annotations/auto_lang_ann.npy", f"{path} does not exist")
    ann = np.load(path, allow_pickle=True).item()
    try:
        indx, texts, tasks = ann["info"]["indx"], ann["language"]["ann"], ann["language"]["task"]
    except (KeyError, TypeError) as e:
        raise DataError(dataset, None, "auto_lang_ann.npy", f"missing {e} (expected info.indx, language.ann, "
                        f"language.task)") from None
    if not len(indx) == len(texts) == len(tasks):
        raise DataError(dataset, None, "auto_lang_ann.npy", f"{len(indx)} segments, {len(texts)} texts, "
                        f"{len(tasks)} tasks")
    return [(int(s), int(e)) for s, e in indx], [str(t) for t in texts], [str(t) for t in tasks]


def play_segments(recordings: np.ndarray, lang: list[tuple[int, int]], mode: str) -> list[tuple[int, int]]:
    """Inclusive [start, end] segments for pretraining: recordings, or their runs outside annotations."""
    if mode not in PLAY_MODES:
        raise ValueError(f"play mode {mode!r} is not one of {PLAY_MODES}")
    if mode == "none":
        return []
    if mode == "all":
        return [(int(s), int(e)) for s, e in recordings]
    out = []
    for s, e in recordings:
        covered = np.zeros(int(e) - int(s) + 1, bool)
        for ls, le in lang:
            lo, hi = max(ls, s), min(le, e)
            if lo <= hi:
                covered[lo - s:hi - s + 1] = True
        free = np.flatnonzero(~covered)
        if len(free):
            breaks = np.flatnonzero(np.diff(free) > 1)
            for a, b in zip(np.r_[0, breaks + 1], np.r_[breaks, len(free) - 1]):
                out.append((int(s + free[a]), int(s + free[b])))
    return out


def _episode(read: FrameReader, start: int, end: int, text: str, task: str, annotation: int, pool) -> dict:
    frames = [read(i) for i in range(start, end + 1)]
    encoded = list(pool.map(encode_jpeg, [f["rgb_static"] for f in frames] + [f["rgb_gripper"] for f in frames]))
    n = len(frames)
    f32 = lambda x: np.asarray(x, np.float32)  # noqa: E731
    steps = [{
        "observation": {"rgb_static": encoded[k], "rgb_gripper": encoded[n + k], "robot_obs": f32(f["robot_obs"]),
                        "scene_obs": f32(f["scene_obs"])},
        "action": f32(f["rel_actions"]), "action_abs": f32(f["actions"]), "frame_id": start + k,
        "language_instruction": text, "is_first": k == 0, "is_last": k == n - 1, "is_terminal": k == n - 1,
    } for k, f in enumerate(frames)]
    return {"steps": steps, "episode_metadata": {"frame_start": start, "frame_end": end, "task": task,
                                                 "annotation": annotation}}


def convert_calvin(calvin_dir: str, out_dir: str, name: str | None = None, play: str = "outside",
                   except_lang_idx: str | None = None, overwrite: bool = False, progress: bool = True,
                   workers: int | None = None) -> list[str]:
    """Convert one CALVIN split folder; returns the builder directories written."""
    base = os.path.basename(os.path.normpath(calvin_dir))
    name = name or ("calvin" if base == "training" else f"calvin_{base}")
    rec_path = os.path.join(calvin_dir, "ep_start_end_ids.npy")
    if not os.path.exists(rec_path):
        raise DataError(name, None, "ep_start_end_ids.npy", f"{rec_path} does not exist")
    recordings = np.load(rec_path).reshape(-1, 2)
    lang, texts, tasks = load_annotations(calvin_dir, name)
    if except_lang_idx:
        segments = [(int(s), int(e)) for s, e in np.load(except_lang_idx, allow_pickle=True).reshape(-1, 2)]
    else:
        segments = play_segments(recordings, lang, play)
    first = FrameReader(calvin_dir, name)(lang[0][0] if lang else int(recordings[0][0]))
    features = calvin_features(first["rgb_static"].shape, first["rgb_gripper"].shape, first["scene_obs"].shape[0])
    written = []
    jobs = [(name, [(s, e, texts[i], tasks[i], i) for i, (s, e) in enumerate(lang)])]
    if segments:
        jobs.append((f"{name}_play", [(s, e, "", "play", -1) for s, e in segments]))
    with ThreadPoolExecutor(workers) as pool:
        for builder, segs in jobs:
            read = FrameReader(calvin_dir, builder)
            episodes = (_episode(read, s, e, t, k, a, pool)
                        for s, e, t, k, a in tqdm(segs, desc=f"convert {builder}", unit="seg", disable=not progress))
            written.append(write_rlds(out_dir, builder, features, episodes, overwrite=overwrite,
                                      description=f"CALVIN {base} from {calvin_dir}: {len(segs)} segments"))
    return written
