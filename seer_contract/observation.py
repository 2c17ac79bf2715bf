"""What a policy step takes: one observation for N worlds, checked before anything reaches the device.

  obs = {"rgb_static": (N, H, W, 3) uint8, "rgb_gripper": (N, H', W', 3) uint8,
         "state": (N, state_dim) finite numbers, "instruction": a list of N str}
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

OBS_KEYS = ("rgb_static", "rgb_gripper", "state", "instruction")


class ObservationError(ValueError):
    """An observation is missing a key or has a wrong shape, dtype or value."""


def check_observation(obs: Mapping[str, Any], num_worlds: int, state_dim: int,
                      image_shapes: Mapping[str, tuple[int, int]] | None = None) -> dict[str, np.ndarray]:
    """The step inputs of `obs`: {"rgb_static", "rgb_gripper": uint8 arrays, "state": float32 (N, state_dim)}.

    `image_shapes` fixes the accepted (H, W) per camera; None accepts any size. Raises `ObservationError`
    naming the key and what was expected.
    """
    if not isinstance(obs, Mapping):
        raise ObservationError(f"an observation is a mapping with keys {OBS_KEYS}, got {type(obs).__name__}")
    missing = [k for k in OBS_KEYS if k not in obs]
    if missing:
        raise ObservationError(f"observation lacks {missing}; expected keys {OBS_KEYS}")
    n = num_worlds
    out = {}
    for key in ("rgb_static", "rgb_gripper"):
        img = np.asarray(obs[key])
        want = (n, *image_shapes[key], 3) if image_shapes else (n, "H", "W", 3)
        if img.ndim != 4 or img.shape[0] != n or img.shape[3] != 3 or (
                image_shapes and img.shape[1:3] != tuple(image_shapes[key])):
            raise ObservationError(f"{key} must be uint8 {want}, got shape {img.shape}")
        if img.dtype != np.uint8:
            raise ObservationError(f"{key} must be uint8 {want}, got dtype {img.dtype}")
        out[key] = img
    state = np.asarray(obs["state"])
    if state.shape != (n, state_dim) or not np.issubdtype(state.dtype, np.number):
        raise ObservationError(f"state must be numbers ({n}, {state_dim}), got {state.dtype} {state.shape}")
    if not np.all(np.isfinite(state)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(state))[0])
        raise ObservationError(f"state has a non-finite value {state[bad]} at (world, dim) {bad}")
    out["state"] = state.astype(np.float32)
    instr = obs["instruction"]
    if isinstance(instr, str) or len(instr) != n or not all(isinstance(t, str) for t in instr):
        raise ObservationError(f"instruction must be a list of {n} strings, got {instr!r:.200}")
    return out
