"""Action normalization: the reference's fixed scaling and the stats-based modes.

Only the 6 arm values are normalised; the gripper (internal +1 open / -1 close, possibly continuous)
becomes the {0, 1} target with 1 = open (value > 0). Modes:
  fixed     arm * fixed_scale (per dataset: DROID/OXE 1/0.02 position, 1/0.05 orientation; CALVIN,
            LIBERO, TACO and our sim 1), no clipping (the reference)
  mean_std  (arm - mean) / std (std floored at 1e-6); dimensions with std < 1e-6 stay at 0
  q01_q99   2 (arm - q01) / (q99 - q01) - 1, clipped to [-1, 1] (Octo's bounds mode)
  none      arm as standardized
State is never normalised (the model's state encoder sees it raw, as in the reference).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import get_args

import numpy as np

from seer_contract.norm_stats import Normalization

MODES: tuple[str, ...] = get_args(Normalization)  # also the modes a saved norm-stats file may name
EPS = 1e-6


@dataclass(frozen=True)
class Normalizer:
    mode: str
    fixed_scale: tuple[float, ...]
    stats: dict | None = None  # the "action" part of a stats file: mean, std, q01, q99 (7 values each)

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"normalization {self.mode!r} is not one of {MODES}")
        if self.mode in ("mean_std", "q01_q99") and not self.stats:
            raise ValueError(f"normalization {self.mode!r} needs dataset stats (run `seer-jax data stats`)")

    def _arrays(self):
        s = self.stats
        if self.mode == "mean_std":
            return np.asarray(s["mean"][:6], np.float32), np.maximum(np.asarray(s["std"][:6], np.float32), EPS)
        lo, hi = np.asarray(s["q01"][:6], np.float32), np.asarray(s["q99"][:6], np.float32)
        return lo, np.maximum(hi - lo, EPS)

    def arm(self, arm: np.ndarray) -> np.ndarray:
        arm = np.asarray(arm, np.float32)
        if self.mode == "none":
            return arm
        if self.mode == "fixed":
            return arm * np.asarray(self.fixed_scale, np.float32)
        a, b = self._arrays()
        if self.mode == "mean_std":
            return (arm - a) / b
        return np.clip(2.0 * (arm - a) / b - 1.0, -1.0, 1.0)

    def arm_inverse(self, arm: np.ndarray) -> np.ndarray:
        """Normalised arm values back to the standardized units (for the policy)."""
        arm = np.asarray(arm, np.float32)
        if self.mode == "none":
            return arm
        if self.mode == "fixed":
            return arm / np.asarray(self.fixed_scale, np.float32)
        a, b = self._arrays()
        if self.mode == "mean_std":
            return arm * b + a
        return (arm + 1.0) / 2.0 * b + a

    def __call__(self, action: np.ndarray) -> np.ndarray:
        """(..., 7) standardized actions -> (..., 7): normalised arm, gripper target in {0, 1} (1 = open)."""
        action = np.asarray(action, np.float32)
        grip = (action[..., 6:7] > 0).astype(np.float32)
        return np.concatenate([self.arm(action[..., :6]), grip], axis=-1)

    def metadata(self) -> dict:
        return {"mode": self.mode, "fixed_scale": list(self.fixed_scale),
                "action_stats": {k: list(map(float, v)) for k, v in (self.stats or {}).items()
                                 if k in ("mean", "std", "q01", "q99")}}
