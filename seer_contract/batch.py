"""The train batch: its keys, shapes and dtypes, the window rule, and how a global batch splits.

A per-host batch of B windows of L frames (K history frames the model reads, K' = K - atten_goal
supervised steps, foresight horizon n, action chunks of A steps, S x S views):
  frames        uint8 (B, L, 2, S, S, 3)  view 0 static, view 1 wrist
  frame_mask    bool (B, L)               true where the frame is real data
  state         float32 (B, L, 7 | 8)
  actions       float32 (B, K', A, 7)     normalised arm (6) + gripper target (1 = open)
  action_mask   bool (B, K', A)
  instruction   str (B,)
and, from the data loader, episode_step int32 (B,). A frozen-feature batch carries, in place of `frames`:
  vision_features   float (B, K, 2, 1 + P, width)  stored MAE features of the K frames the model reads
  foresight_frames  uint8 (B, K', 2, S, S, 3)      frames t + n of the supervised steps (the targets)
A clip batch (`data.windows_per_clip` G > 1) carries, in place of `frames`, the frames of B / G clips:
  clip_frames       uint8 (B / G, G + L - 1, 2, S, S, 3)
where clip c holds windows c G .. c G + G - 1, G windows of one episode starting at consecutive steps, so
window g of a clip is its frames g .. g + L - 1 (`clip_windows`); the per-window keys stay (B, ...).

The window rule: L >= max(K, K' + n), so the model's K frames and every foresight target t + n lie inside
the window. A global batch splits over processes (each reads its share) and then into grad_accum
micro-batches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FRAMES = "frames"
FRAME_MASK = "frame_mask"
STATE = "state"
ACTIONS = "actions"
ACTION_MASK = "action_mask"
INSTRUCTION = "instruction"
EPISODE_STEP = "episode_step"
FEATURES = "vision_features"
FORESIGHT = "foresight_frames"
CLIP_FRAMES = "clip_frames"

PIXEL_KEYS = (FRAMES, FRAME_MASK, STATE, ACTIONS, ACTION_MASK, INSTRUCTION)
FEATURE_KEYS = (FEATURES, FORESIGHT) + PIXEL_KEYS[1:]
CLIP_KEYS = (CLIP_FRAMES,) + PIXEL_KEYS[1:]


def window_needed(seq_len: int, supervised: int, future_steps: int) -> int:
    """max(K, K' + n): the frames a window must hold."""
    return max(seq_len, supervised + future_steps)


def per_host_batch(global_batch: int, process_count: int, grad_accum: int = 1) -> int:
    """This process's share of a global batch; a ValueError when it does not split into `grad_accum`
    micro-batches on each of `process_count` processes."""
    if grad_accum < 1 or global_batch % (grad_accum * process_count):
        raise ValueError(f"the global batch {global_batch} is not divisible by grad_accum ({grad_accum}) x "
                         f"processes ({process_count})")
    return global_batch // process_count


def micro_batch(global_batch: int, grad_accum: int, process_count: int = 1) -> int | None:
    """The global micro-batch global_batch / grad_accum, or None when the batch does not split."""
    if grad_accum < 1 or global_batch % (grad_accum * process_count):
        return None
    return global_batch // grad_accum


def keys_of(batch) -> tuple[str, ...]:
    """The keys a batch must hold: the frozen-feature keys where it carries features, the clip keys where it
    carries clips, else the pixel keys."""
    return FEATURE_KEYS if FEATURES in batch else CLIP_KEYS if CLIP_FRAMES in batch else PIXEL_KEYS


def windows_per_clip(batch) -> int:
    """G of a clip batch (its windows, `frame_mask` rows, per `clip_frames` row), from the shapes alone (so
    also while tracing); a ValueError when they do not make the clip layout."""
    clips, (windows, length) = batch[CLIP_FRAMES].shape[:2], batch[FRAME_MASK].shape[:2]
    num, frames = clips
    g = windows // num if num else 0
    if g < 1 or g * num != windows or frames != g + length - 1:
        raise ValueError(f"{CLIP_FRAMES} {tuple(clips)} and {FRAME_MASK} {(windows, length)} do not make clips of "
                         f"G windows of L frames: (B / G, G + L - 1) and (B, L)")
    return g


def clip_windows(clips, windows_per_clip: int, first: int, count: int):
    """Per-clip arrays (C, G + L - 1, ...) -> the windows' frames first .. first + count - 1 (C G, count, ...):
    window g of a clip is its frames g .. g + L - 1. Numpy or JAX arrays."""
    idx = np.arange(windows_per_clip)[:, None] + first + np.arange(count)[None, :]
    if idx.size and idx.max() >= clips.shape[1]:
        raise ValueError(f"clips of {clips.shape[1]} frames do not hold frames {first} .. {first + count - 1} of "
                         f"{windows_per_clip} windows")
    return clips[:, idx].reshape(clips.shape[0] * windows_per_clip, count, *clips.shape[2:])


@dataclass(frozen=True)
class BatchSpec:
    """What a per-host train batch holds, from the model's and the data's numbers."""

    seq_len: int  # K
    supervised: int  # K'
    future_steps: int  # n
    chunk: int  # A
    image_size: int  # S
    state_dim: int  # 7, or 8 with the two finger positions
    num_patches: int  # P, of the frozen-feature layout
    vit_width: int
    windows_per_clip: int = 1  # G: a clip batch's windows per clip

    @property
    def window(self) -> int:
        return window_needed(self.seq_len, self.supervised, self.future_steps)

    def check_batch(self, batch, batch_size: int) -> None:
        """Raise a ValueError naming the key when a per-host batch of `batch_size` does not match."""
        keys = keys_of(batch)
        missing = [k for k in keys if k not in batch]
        if missing:
            raise ValueError(f"the data source's batch lacks {missing}; it has {sorted(batch)}")
        mask = np.asarray(batch[FRAME_MASK])
        L = mask.shape[1] if mask.ndim == 2 else None
        s, kp, a = self.image_size, self.supervised, self.chunk
        expect = {
            FRAME_MASK: ((batch_size, L), np.bool_),
            STATE: ((batch_size, L, self.state_dim), np.float32),
            ACTIONS: ((batch_size, kp, a, 7), np.float32),
            ACTION_MASK: ((batch_size, kp, a), np.bool_),
        }
        if keys is CLIP_KEYS:
            g = self.windows_per_clip
            if g < 2 or batch_size % g:
                raise ValueError(f"a batch of {batch_size} windows carries {CLIP_FRAMES!r}, but data.windows_per_clip="
                                 f"{g} (a clip batch needs G > 1 dividing the batch)")
            expect[CLIP_FRAMES] = ((batch_size // g, g + L - 1, 2, s, s, 3), np.uint8)
        elif self.windows_per_clip > 1:
            raise ValueError(f"data.windows_per_clip={self.windows_per_clip} expects {CLIP_FRAMES!r} in the batch; "
                             f"it has {sorted(batch)}")
        if keys is FEATURE_KEYS:
            feats = np.asarray(batch[FEATURES])
            want = (batch_size, self.seq_len, 2, 1 + self.num_patches, self.vit_width)
            if feats.shape != want or feats.dtype.kind != "f":
                raise ValueError(f"batch[{FEATURES!r}] is {feats.dtype} {feats.shape}; expected float {want}")
            expect[FORESIGHT] = ((batch_size, kp, 2, s, s, 3), np.uint8)
        elif keys is PIXEL_KEYS:
            expect[FRAMES] = ((batch_size, L, 2, s, s, 3), np.uint8)
        for key, (shape, dtype) in expect.items():
            arr = np.asarray(batch[key])
            if arr.shape != shape or arr.dtype != dtype:
                raise ValueError(f"batch[{key!r}] is {arr.dtype} {arr.shape}; expected {np.dtype(dtype)} {shape}")
        if L < self.window:
            raise ValueError(f"the batch's windows hold {L} frames; the model needs {self.window} "
                             f"(max(K={self.seq_len}, K'={kp} + n={self.future_steps})): set data.window >= "
                             f"{self.window}")
        if np.shape(batch[INSTRUCTION]) != (batch_size,):
            raise ValueError(f"batch[{INSTRUCTION!r}] has shape {np.shape(batch[INSTRUCTION])}; expected "
                             f"({batch_size},)")
