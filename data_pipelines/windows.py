"""Seer windows over one trajectory: frames, masks, state, action chunks (pure numpy).

A window starting at step s holds L frames s .. s+L-1; frames past the episode end repeat the last frame
(and state) and are marked false in `frame_mask`. Action chunk j of window step t is action[s+t+j] for
t < K' and j < A; chunks past the end hold zero arm values and the last gripper action (the reference's
padding) and are false in `action_mask`. The masks are always truthful; `WindowSpec.pad_mask=False` makes
the losses ignore them (the reference) and restricts starts to full windows (see `window_starts`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class WindowSpec:
    length: int  # L frames loaded
    supervised: int  # K' steps with action chunks
    chunk: int  # A actions per chunk
    pad_mask: bool = True

    def __post_init__(self):
        if self.length < 1 or self.supervised < 1 or self.chunk < 1:
            raise ValueError(f"window sizes must be positive: L={self.length}, K'={self.supervised}, A={self.chunk}")


def window_starts(num_steps: int, spec: WindowSpec) -> np.ndarray:
    """Start steps of the windows of an episode with `num_steps` steps.

    With padding masks every step starts a window (0 .. T-1), so every step is supervised at every
    window position. Without them (the reference's CALVIN sampling) only full windows (0 .. T-L) are
    used; an episode shorter than L still gives its one window at 0.
    """
    if spec.pad_mask:
        return np.arange(num_steps, dtype=np.int64)
    return np.arange(max(num_steps - spec.length, 0) + 1, dtype=np.int64)


def frame_indices(start: int, num_steps: int, length: int) -> tuple[np.ndarray, np.ndarray]:
    """(L,) step indices (clamped to the last step) and (L,) mask of real frames."""
    raw = start + np.arange(length)
    return np.minimum(raw, num_steps - 1), raw < num_steps


def action_chunks(action: np.ndarray, start: int, spec: WindowSpec) -> tuple[np.ndarray, np.ndarray]:
    """(K', A, 7) chunks and (K', A) mask from a (T, 7) action array."""
    t = action.shape[0]
    raw = start + np.arange(spec.supervised)[:, None] + np.arange(spec.chunk)[None, :]
    mask = raw < t
    chunks = action[np.minimum(raw, t - 1)].copy()
    chunks[~mask, :6] = 0.0
    chunks[~mask, 6] = action[t - 1, 6]
    return chunks, mask


def window_instructions(language: np.ndarray, start: int, length: int) -> list[str]:
    """Sorted distinct non-empty instructions of the window's real steps."""
    rows = language[start:start + length].reshape(-1)
    return sorted({s for s in rows if s})
