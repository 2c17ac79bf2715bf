"""Window sampling: windows drawn without replacement from a pool of decoded trajectories.

Each epoch visits this host's episodes in a seeded permutation. Decoded trajectories enter the pool until
it holds `capacity` frames (an episode still in the pool is not read again for the next epoch); every
draw picks a trajectory with probability proportional to its windows not yet drawn and takes its next
window from a seeded permutation of its starts, so each window of each episode is drawn exactly once per
epoch and a trajectory leaves the pool when it has none left. Decoding each frame once serves all the
windows that contain it.

`state()` is JSON-able: the epoch and cursor of the next episode, the pool's members (epoch, position,
windows drawn) and the generator state. `restore()` re-reads the members and continues from the cursor,
so the resumed sequence of windows is the same. Filtered and skipped episodes are counted in `counts`.

An optional `store` (`assembly.CropProcesses`, `augment.EdgePadding`) sees every trajectory enter the pool
(`store.enter(traj)` returns the one the pool keeps, edge-padded for the random shift) and leave it
(`store.leave(traj)`), on every path: drawn out, restore, close.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

import numpy as np

from data_pipelines.errors import DataError
from data_pipelines.schema import Trajectory
from data_pipelines.windows import WindowSpec, window_starts

MAX_REPORTED = 5


@dataclass
class _Entry:
    epoch: int
    pos: int
    starts: np.ndarray
    drawn: int
    traj: Trajectory

    @property
    def left(self) -> int:
        return len(self.starts) - self.drawn


def _new_counts() -> dict:
    return {"episodes": 0, "windows": 0, "epochs_started": 1, "filtered": {}, "skipped_bad": 0, "bad": []}


class WindowPool:
    def __init__(self, source, window: WindowSpec, capacity: int, seed: int, store=None):
        if len(source) == 0:
            raise DataError(source.name, None, None, "no episodes for this process")
        self.source, self.window, self.capacity, self.seed = source, window, max(1, capacity), seed
        self.store = store
        self.entries: list[_Entry] = []
        self._start(epoch=0, cursor=0, members=[], rng_state=None, counts=_new_counts())

    # -------------------------------------------------------------------------------------- ordering
    def order(self, epoch: int) -> np.ndarray:
        return np.random.default_rng([self.seed, epoch]).permutation(self.source.positions)

    def _window_order(self, epoch: int, pos: int, num_steps: int) -> np.ndarray:
        starts = window_starts(num_steps, self.window)
        return np.random.default_rng([self.seed, epoch, pos, 1]).permutation(starts)

    def _positions(self, epoch: int, cursor: int, members: list, meta: collections.deque):
        # `meta` is bound per stream: a stream abandoned by `restore` must not feed the new one.
        for e, p, _ in members:
            meta.append((e, p, None))
            yield p
        while True:
            order = self.order(epoch)
            for c in range(cursor, len(order)):
                meta.append((epoch, int(order[c]), c))
                yield int(order[c])
            epoch, cursor = epoch + 1, 0

    def _start(self, epoch, cursor, members, rng_state, counts):
        if getattr(self, "_items", None) is not None:
            self._items.close()  # stops the previous reader (its tf.data pipeline is released)
        self._leave_all()
        self.next_epoch, self.next_cursor = epoch, cursor
        self.counts = counts
        self.rng = np.random.default_rng(self.seed)
        if rng_state is not None:
            self.rng.bit_generator.state = rng_state
        self._meta: collections.deque = collections.deque()
        self._replay = {(e, p): d for e, p, d in members}
        self._items = self.source.read(self._positions(epoch, cursor, members, self._meta))
        self._since_kept = 0
        self._order = (-1, None)
        for _ in members:  # re-read the pool as it was
            self._pull()

    # -------------------------------------------------------------------------------------- filling
    def _pull(self) -> None:
        item = next(self._items)
        epoch, pos, cursor = self._meta.popleft()
        if item.pos != pos:
            raise RuntimeError(f"{self.source.name}: got episode {item.pos}, expected {pos}")
        if cursor is not None:  # a new episode from the stream (not a replayed pool member)
            if cursor + 1 >= len(self.source):
                self.next_epoch, self.next_cursor = epoch + 1, 0
                self.counts["epochs_started"] += 1
            else:
                self.next_epoch, self.next_cursor = epoch, cursor + 1
        if item.trajectory is None:
            if item.bad:
                self.counts["skipped_bad"] += 1
                if len(self.counts["bad"]) < MAX_REPORTED:
                    self.counts["bad"].append(item.reason)
            else:
                self.counts["filtered"][item.reason] = self.counts["filtered"].get(item.reason, 0) + 1
            self._since_kept += 1
            if self._since_kept > len(self.source):
                raise DataError(self.source.name, None, None, f"no usable episode in a whole epoch "
                                f"({self.counts['filtered']} filtered, {self.counts['skipped_bad']} bad)")
            return
        self._since_kept = 0
        traj = item.trajectory
        starts = self._window_order(epoch, pos, len(traj))
        drawn = self._replay.pop((epoch, pos), 0) if cursor is None else 0
        if cursor is not None:
            self.counts["episodes"] += 1
        if self.store is not None:
            traj = self.store.enter(traj)
        self.entries.append(_Entry(epoch, pos, starts, drawn, traj))
        self.frames += len(traj)

    def _next_position(self) -> int:
        if self._order[0] != self.next_epoch:
            self._order = (self.next_epoch, self.order(self.next_epoch))
        return int(self._order[1][self.next_cursor])

    def _fill(self) -> None:
        # Up to `capacity` frames. An episode still in the pool from the previous epoch is not read again
        # before it has left it, so every window is drawn once per epoch even when the pool spans epochs.
        while not self.entries or self.frames < self.capacity:
            nxt = self._next_position()
            if any(e.pos == nxt for e in self.entries):
                break
            self._pull()

    # -------------------------------------------------------------------------------------- drawing
    def draw(self) -> tuple[Trajectory, int]:
        """The next window: (trajectory, start step)."""
        self._fill()
        left = np.fromiter((e.left for e in self.entries), np.int64, len(self.entries))
        cum = np.cumsum(left)
        i = int(np.searchsorted(cum, self.rng.integers(cum[-1]), side="right"))
        e = self.entries[i]
        start = int(e.starts[e.drawn])
        e.drawn += 1
        self.counts["windows"] += 1
        if e.left == 0:
            self.entries.pop(i)
            self.frames -= len(e.traj)
            if self.store is not None:
                self.store.leave(e.traj)
        return e.traj, start

    def _leave_all(self) -> None:
        if self.store is not None:
            for e in self.entries:
                self.store.leave(e.traj)
        self.entries, self.frames = [], 0

    def close(self) -> None:
        """Release the reader (its tf.data pipeline) and the pool's frames."""
        self._items.close()
        self._leave_all()

    # -------------------------------------------------------------------------------------- resuming
    def state(self) -> dict:
        return {"epoch": self.next_epoch, "cursor": self.next_cursor,
                "members": [[e.epoch, e.pos, e.drawn] for e in self.entries],
                "rng": self.rng.bit_generator.state, "counts": self.counts}

    def restore(self, state: dict) -> None:
        self._start(int(state["epoch"]), int(state["cursor"]), [tuple(m) for m in state["members"]],
                    state["rng"], {**_new_counts(), **state["counts"]})
