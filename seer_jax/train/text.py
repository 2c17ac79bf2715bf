"""Instruction strings -> CLIP token ids on the host, one tokenization per unique string.

Training batches carry `instruction` (B,) strings; the model takes `text_tokens` (B, 77) int32. This is the
one place the text path goes through; the tokenizer is `seer_jax.model.tokenizer.load_tokenizer()` unless
another callable `texts -> (N, 77) int32` is given.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np


class InstructionTokenizer:
    def __init__(self, tokenizer: Callable[[Sequence[str]], np.ndarray] | None = None, context_length: int = 77):
        self._tokenizer = tokenizer
        self._cache: dict[str, np.ndarray] = {}
        self.context_length = context_length

    def _tok(self):
        if self._tokenizer is None:
            from seer_jax.model.tokenizer import load_tokenizer

            self._tokenizer = load_tokenizer()
        return self._tokenizer

    def __call__(self, instructions) -> np.ndarray:
        texts = [t.decode() if isinstance(t, bytes) else str(t) for t in np.asarray(instructions).reshape(-1)]
        new = sorted({t for t in texts if t not in self._cache})
        if new:
            ids = np.asarray(self._tok()(new), dtype=np.int32)
            if ids.shape != (len(new), self.context_length):
                raise ValueError(f"the tokenizer returned {ids.shape} for {len(new)} texts; expected "
                                 f"({len(new)}, {self.context_length})")
            self._cache.update(zip(new, ids))
        out = np.stack([self._cache[t] for t in texts]) if texts else np.zeros((0, self.context_length), np.int32)
        return out.reshape(*np.shape(instructions), self.context_length)
