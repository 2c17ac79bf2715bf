"""Instruction strings -> CLIP text features, from a precomputed table or the tokenizer + text encoder."""

from __future__ import annotations

from collections import OrderedDict
from typing import Callable, Mapping, Sequence

import numpy as np

from seer_contract.observation import ObservationError


class InstructionEncoder:
    """Instruction strings -> CLIP text features (n, E), from a precomputed table or an encoder, memoised.

    `encode(texts) -> (n, E)` is the tokenizer + text encoder; without it only `table` entries are known.
    """

    def __init__(self, encode: Callable[[list[str]], np.ndarray] | None = None,
                 table: Mapping[str, np.ndarray] | None = None, max_memo: int = 4096):
        self._encode = encode
        self._table = {k: np.asarray(v, np.float32) for k, v in (table or {}).items()}
        self._memo: OrderedDict[str, np.ndarray] = OrderedDict()
        self._max_memo = max_memo

    def known(self) -> list[str]:
        return sorted(self._table)

    def __call__(self, texts: Sequence[str]) -> np.ndarray:
        todo = sorted({t for t in texts if t not in self._table and t not in self._memo})
        if todo:
            if self._encode is None:
                raise ObservationError(
                    f"instruction {todo[0]!r} has no precomputed embedding and this policy has no tokenizer; "
                    f"known instructions: {self.known()}")
            for t, f in zip(todo, np.asarray(self._encode(todo), np.float32)):
                self._memo[t] = f
            while len(self._memo) > self._max_memo:
                self._memo.popitem(last=False)
        return np.stack([self._table[t] if t in self._table else self._memo[t] for t in texts])


def default_tokenizer(texts: Sequence[str]) -> np.ndarray:
    """The project's CLIP tokenizer (`seer_jax.model.tokenizer`), loaded on first use: texts -> (n, 77) int32."""
    from seer_jax.model.tokenizer import load_tokenizer

    return load_tokenizer()(texts)
