"""The internal frame schema every standardize function produces: one `Trajectory` per episode.

  primary   uint8 (T, S, S, 3)   static / third-person view, already resized to the model size S
  wrist     uint8 (T, S, S, 3)   wrist view, or None when the dataset has no wrist camera (fed as black)
  state     float32 (T, 7)       EEF xyz, extrinsic-xyz Euler, gripper (+1 open, -1 closed)
  fingers   float32 (T, 2)       two finger positions (for gripper_width models), or None
  action    float32 (T, 7)       arm delta position (3) + delta orientation (3) in the dataset's native
                                 units (scaled later by the normaliser), gripper in [-1, 1], +1 = open
  language  object (T, M)        M instruction strings per step ("" = none)
  step      int64 (T,)           step ids within the source episode (frame ids for CALVIN)
  dataset, episode               names for error messages and reports
  pads      (int, int)           edge padding applied to (primary, wrist) when the trajectory entered a
                                 window pool, so its images are (T, S + 2 pad, S + 2 pad, 3); readers give
                                 (0, 0), the schema proper
  vision_features (T, 2, 1 + P, width) float  frozen-feature mode only (`data_pipelines.source_features`): the
                                 stored MAE features of both views; primary and wrist then hold the stored
                                 frames at model size (the foresight targets), unpadded
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from data_pipelines.errors import DataError


@dataclass
class Trajectory:
    dataset: str
    episode: str
    primary: np.ndarray
    wrist: np.ndarray | None
    state: np.ndarray
    action: np.ndarray
    language: np.ndarray
    step: np.ndarray
    fingers: np.ndarray | None = None
    pads: tuple[int, int] = (0, 0)
    vision_features: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.state.shape[0])

    def error(self, key: str, message: str) -> DataError:
        return DataError(self.dataset, self.episode, key, message)


def _expect(traj: Trajectory, key: str, arr, shape: tuple, dtype) -> None:
    if arr is None:
        raise traj.error(key, "missing")
    if arr.dtype != dtype:
        raise traj.error(key, f"expected dtype {np.dtype(dtype)}, got {arr.dtype}")
    if len(arr.shape) != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        raise traj.error(key, f"expected shape {shape}, got {arr.shape}")


def validate(traj: Trajectory) -> Trajectory:
    """Check shapes, dtypes, finiteness and the gripper range; raise a `DataError` naming the key."""
    t = int(np.asarray(traj.state).shape[0]) if traj.state is not None and np.ndim(traj.state) else 0
    if t == 0:
        raise traj.error("steps", "empty episode (no steps)")
    size = traj.primary.shape[1] - 2 * traj.pads[0] if traj.primary is not None and traj.primary.ndim == 4 else None
    p0, p1 = (size + 2 * p if size is not None else None for p in traj.pads)
    _expect(traj, "primary", traj.primary, (t, p0, p0, 3), np.uint8)
    if traj.wrist is not None:
        _expect(traj, "wrist", traj.wrist, (t, p1, p1, 3), np.uint8)
    _expect(traj, "state", traj.state, (t, 7), np.float32)
    _expect(traj, "action", traj.action, (t, 7), np.float32)
    _expect(traj, "step", traj.step, (t,), np.int64)
    if traj.language.dtype != object or traj.language.ndim != 2 or traj.language.shape[0] != t:
        raise traj.error("language", f"expected an object array of shape ({t}, M), got "
                                     f"{traj.language.dtype} {traj.language.shape}")
    if traj.fingers is not None:
        _expect(traj, "fingers", traj.fingers, (t, 2), np.float32)
    if traj.vision_features is not None:
        f = traj.vision_features
        if f.ndim != 4 or f.shape[:2] != (t, 2) or f.dtype.kind != "f":
            raise traj.error("vision_features", f"expected float ({t}, 2, 1 + P, width) features, got {f.dtype} "
                                                f"{f.shape}")
    for key in ("state", "action", "fingers"):
        arr = getattr(traj, key)
        if arr is not None and not np.isfinite(arr).all():
            bad = np.argwhere(~np.isfinite(arr))[0]
            raise traj.error(key, f"non-finite value {arr[tuple(bad)]} at step {bad[0]}, dim {bad[1]}")
    g = traj.action[:, 6]
    if np.abs(g).max() > 1.0 + 1e-5:
        i = int(np.abs(g).argmax())
        raise traj.error("action", f"gripper action {g[i]} at step {i} is outside [-1, 1] (the internal "
                                   f"convention is +1 open / -1 close)")
    return traj
