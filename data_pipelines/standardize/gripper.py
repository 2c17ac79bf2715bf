"""A dataset's gripper values -> the internal gripper, +1 open / -1 closed (float64 arrays of shape (T,)).

A dataset spec names which value of its gripper key means open and which closed (`open`, `closed`); the
conversions below take the values and those two, so the direction of either convention is one sign.
"""

from __future__ import annotations

import numpy as np


def continuous(values: np.ndarray, open_value: float, closed_value: float) -> np.ndarray:
    """[closed, open] mapped linearly onto [-1, +1], clipped."""
    v = np.asarray(values, np.float64)
    return np.clip((2.0 * v - (open_value + closed_value)) / (open_value - closed_value), -1.0, 1.0)


def binary(values: np.ndarray, open_value: float, closed_value: float, threshold: float) -> np.ndarray:
    """+1 where a value lies strictly on the open side of `threshold`, else -1."""
    v = np.asarray(values, np.float64)
    is_open = v < threshold if open_value < closed_value else v > threshold
    return np.where(is_open, 1.0, -1.0)


def relative(values: np.ndarray, open_value: float, closed_value: float, threshold: float) -> np.ndarray:
    """Relative commands (near `closed`: close, near `open`: open, |v| <= threshold: keep) -> the absolute
    open state. Before the first command the gripper is taken to be in the state opposite to it (open if the
    first command closes); with no command at all it is open."""
    toward_close = np.asarray(values, np.float64) * np.sign(closed_value - open_value)
    out = np.empty(toward_close.shape, np.float64)
    commands = np.flatnonzero(np.abs(toward_close) > threshold)
    current = 1.0 if len(commands) == 0 or toward_close[commands[0]] > 0 else -1.0
    for i, r in enumerate(toward_close):
        if r > threshold:
            current = -1.0
        elif r < -threshold:
            current = 1.0
        out[i] = current
    return out


def observed_changes(values: np.ndarray, open_value: float, closed_value: float) -> np.ndarray:
    """Commands derived from an observed gripper opening (the reference's DROID gripper): moving toward
    `closed` -> -1, toward `open` -> +1, unchanged -> the previous command, the first step +1."""
    toward_close = np.asarray(values, np.float64) * np.sign(closed_value - open_value)
    out = np.empty(toward_close.shape, np.float64)
    out[0] = 1.0
    for t in range(1, len(toward_close)):
        step = toward_close[t] - toward_close[t - 1]
        out[t] = -1.0 if step > 0 else (1.0 if step < 0 else out[t - 1])
    return out


def previous_command(internal: np.ndarray) -> np.ndarray:
    """The open state from internal commands: the previous step's command, step 0 its own (sign, +1 open)."""
    c = np.where(np.asarray(internal, np.float64) > 0, 1.0, -1.0)
    return np.concatenate([c[:1], c[:-1]])
