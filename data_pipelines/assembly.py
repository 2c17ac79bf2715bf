"""Batch frames cropped by worker processes over shared memory (`LoaderSpec.assembly = "processes"`).

Most of the loader's host work is the random-shift crops: for every window, L frames of two views, each an
S x S crop of an edge-padded decoded frame (`augment.shift_crops`). Threads (`assembly = "threads"`) share one
interpreter lock; worker processes hold none.

Memory: the pools' frames live in a frame arena, segments of `SEGMENT_FRAMES` frame slots (both padded
views of one step per slot), each an anonymous shared file (`os.memfd_create`) whose descriptor went to
every worker over a Unix socket when it was added. A trajectory that enters a window pool has its frames
copied into free slots and edge-padded there (`augment.fill_edges`); one that leaves gives its slots back
once the batch in progress is done, and the next trajectories reuse them. Segments are added when the
free slots run out and kept, so once the pools have filled, entering a trajectory is a copy into memory
already faulted in, in the producer and in every worker (a fresh shared file per trajectory had its
pages allocated and zeroed at first touch, in the serial producer thread). The batches' image arrays are
shared files too, and so is a task table of B rows (frame slots, crop offsets, whether the window has a
wrist view) that the producer rewrites for every batch. Per batch, worker w gets rows [lo, hi) of the
table in one small message and answers when its crops are written; meanwhile the producer fills the
batch's small arrays itself. Nothing is named under /dev/shm, so a container's /dev/shm size does not
bound the pool, and nothing is left behind when a process dies: the kernel frees a file with its last
mapping.

A batch array the loader drops is unmapped from the workers once the batch in progress is done; the
loader's own mappings (and so the batches the consumer holds) stay. Workers run
`python -m data_pipelines.assembly FD`, import only numpy, and exit when their socket closes.
"""

from __future__ import annotations

import dataclasses
import mmap
import os
import pickle
import socket
import subprocess
import sys
import traceback
from typing import Literal

import numpy as np

from data_pipelines.augment import fill_edges, shift_crops

# Who writes a batch's crops (LoaderSpec.assembly): worker processes over shared memory, the loader's
# threads, or "auto" (processes where the platform has memfd_create).
Assembly = Literal["auto", "processes", "threads"]
ALIGN = 64
MAX_MESSAGE = 1 << 16
SEGMENT_FRAMES = 256  # frame slots per arena segment (87 MB at 224 px with pads 10 and 4)
VIEWS = ("primary", "wrist")


def _layout(spec: dict) -> tuple[list, int]:
    """{name: (shape, dtype)} -> ([(name, shape, dtype str, byte offset)], total bytes), 64-byte aligned."""
    layout, offset = [], 0
    for name, (shape, dtype) in spec.items():
        dtype = np.dtype(dtype)
        shape = tuple(int(s) for s in shape)
        layout.append((name, shape, dtype.str, offset))
        offset += -(-int(np.prod(shape, dtype=np.int64)) * dtype.itemsize // ALIGN) * ALIGN
    return layout, max(offset, ALIGN)


def _address(a: np.ndarray) -> int:
    """Where an array's data starts: the same for every array over one batch array's memory."""
    return a.__array_interface__["data"][0]


def _views(mm: mmap.mmap, layout: list) -> dict[str, np.ndarray]:
    return {name: np.ndarray(shape, np.dtype(dt), buffer=mm, offset=off) for name, shape, dt, off in layout}


class ArenaView:
    """One view's frames across the arena's segments, indexed by slot: `view[slot, rows, cols]`."""

    def __init__(self, segments: list, name: str, segment_frames: int):
        self.segments, self.name, self.n = segments, name, segment_frames

    def __getitem__(self, key):
        slot, *rest = key if isinstance(key, tuple) else (key,)
        return self.segments[slot // self.n][self.name][(slot % self.n, *rest)]


class CropProcesses:
    """`workers` processes that write the random-shift crops of a batch of B windows of L frames.

    Used from one thread (the loader's producer). `enter`/`leave` are a window pool's trajectory hooks,
    `empty`/`leave` an `ImageBuffers` allocator; one batch is `begin`, its windows drawn, `submit`, `wait`.
    Trajectories come with (T, size, size, 3) views; the arena pads them by `pads` (static, wrist).
    """

    def __init__(self, workers: int, batch: int, length: int, size: int, pads: tuple[int, int],
                 segment_frames: int | None = None):
        if not hasattr(os, "memfd_create"):
            raise RuntimeError("data.assembly='processes' needs Linux (os.memfd_create); use data.assembly='threads'")
        self.size, self.pads = int(size), tuple(int(p) for p in pads)
        self.frame_shapes = tuple((self.size + 2 * p, self.size + 2 * p, 3) for p in self.pads)
        self.segment_frames = segment_frames or SEGMENT_FRAMES
        self._next_key = 0
        self._keys: dict[int, int] = {}  # batch array's data address -> key, for the arrays mapped in the workers
        self._unmap: list[int] = []  # keys of dropped batch arrays: unmapped once the batch in progress is done
        self.segments: list[dict[str, np.ndarray]] = []  # the arena, as the producer maps it
        self._free: list[int] = []  # free frame slots (a stack)
        self._slots: dict[int, tuple[np.ndarray, bool]] = {}  # id(pooled trajectory) -> (its slots, has wrist)
        self._leaving: dict[int, tuple[np.ndarray, bool]] = {}  # what left while this batch was drawn
        self._building = False
        self._broken: str | None = None
        self._procs: list[subprocess.Popen] = []
        self._socks: list[socket.socket] = []
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
        for _ in range(max(1, workers)):
            mine, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
            fd = theirs.fileno()
            self._procs.append(subprocess.Popen([sys.executable, "-m", "data_pipelines.assembly", str(fd)],
                                                pass_fds=[fd], env=env, stdin=subprocess.DEVNULL))
            theirs.close()
            self._socks.append(mine)
        self._send_all(pickle.dumps(("arena", self.segment_frames)))
        self._table_key, self.table = self._map({"slots": ((batch, length), np.int64),
                                                 "offsets": ((batch, length, 2, 2), np.int32),
                                                 "wrist": ((batch,), np.bool_)})

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self._procs]

    def _map(self, spec: dict, kind: str = "map") -> tuple[int, dict[str, np.ndarray]]:
        layout, size = _layout(spec)
        fd = os.memfd_create("seer-jax-assembly", os.MFD_CLOEXEC)
        try:
            os.ftruncate(fd, size)
            mm = mmap.mmap(fd, size)
            key, self._next_key = self._next_key, self._next_key + 1
            self._send_all(pickle.dumps((kind, key, layout, size)), [fd])
        finally:
            os.close(fd)
        return key, _views(mm, layout)

    def _dead(self, i: int, error: Exception | None = None) -> str:
        p = self._procs[i]
        try:
            p.wait(timeout=1)
        except subprocess.TimeoutExpired:
            pass
        return f"crop worker pid {p.pid} exited (code {p.poll()})" + (f": {error!r}" if error else "")

    def _send(self, i: int, message: bytes, fds: list[int] = ()) -> None:
        try:
            if fds:
                socket.send_fds(self._socks[i], [message], fds)
            else:
                self._socks[i].send(message)
        except OSError as e:
            self._broken = self._dead(i, e)
            raise RuntimeError(self._broken) from e

    def _check(self) -> None:
        if self._broken:
            raise RuntimeError(f"crop workers are unusable after an earlier failure: {self._broken}")

    def _send_all(self, message: bytes, fds: list[int] = ()) -> None:
        self._check()
        for i in range(len(self._socks)):
            self._send(i, message, fds)

    # ------------------------------------------------------------------------------------ the arena
    @property
    def free_slots(self) -> int:
        return len(self._free)

    def _take(self, n: int) -> np.ndarray:
        while len(self._free) < n:  # a new segment, mapped in every worker
            first = len(self.segments) * self.segment_frames
            _, views = self._map({v: ((self.segment_frames, *shape), np.uint8)
                                  for v, shape in zip(VIEWS, self.frame_shapes)}, kind="segment")
            self.segments.append(views)
            self._free.extend(range(first + self.segment_frames - 1, first - 1, -1))
        slots = np.sort(np.asarray(self._free[len(self._free) - n:], np.int64))
        del self._free[len(self._free) - n:]
        return slots

    def enter(self, traj):
        """`traj` with its views copied into arena slots and edge-padded there; the pool keeps the returned
        trajectory, whose `primary` and `wrist` are None (its frames are the slots')."""
        s = self.size
        for v in VIEWS:
            images = getattr(traj, v)
            if images is not None and images.shape[1:] != (s, s, 3):
                raise ValueError(f"{traj.dataset} episode {traj.episode}: {v} frames are {images.shape[1:]}, the "
                                 f"crop processes take ({s}, {s}, 3)")
        slots = self._take(len(traj))
        # runs of consecutive slots within one segment, each one slice copy per view
        cuts = np.flatnonzero((np.diff(slots) != 1) | (np.diff(slots // self.segment_frames) != 0)) + 1
        for lo, hi in zip([0, *cuts.tolist()], [*cuts.tolist(), len(slots)]):
            seg, at = divmod(int(slots[lo]), self.segment_frames)
            for v, pad in zip(VIEWS, self.pads):
                images = getattr(traj, v)
                if images is not None:
                    padded = self.segments[seg][v][at:at + hi - lo]
                    padded[:, pad:pad + s, pad:pad + s] = images[lo:hi]
                    fill_edges(padded, pad)
        pooled = dataclasses.replace(traj, primary=None, wrist=None)
        self._slots[id(pooled)] = (slots, traj.wrist is not None)
        return pooled

    def empty(self, shape: tuple, dtype) -> np.ndarray:
        """A batch array in shared memory, mapped in every worker."""
        key, views = self._map({"a": (shape, dtype)})
        a = views["a"]
        self._keys[_address(a)] = key
        return a

    def leave(self, obj) -> None:
        """A trajectory from `enter` gives its slots back, and an array from `empty` is unmapped from the
        workers; while a batch is being built, only once its crops are done."""
        entry = self._slots.pop(id(obj), None)
        if entry is not None:
            if self._building:
                self._leaving[id(obj)] = entry
            else:
                self._free.extend(entry[0].tolist())
            return
        key = self._keys.pop(_address(obj), None) if isinstance(obj, np.ndarray) else None
        if key is not None:
            self._unmap.append(key)

    # ------------------------------------------------------------------------------------ a batch
    def begin(self) -> None:
        """A batch's windows are about to be drawn: trajectories that leave meanwhile keep their slots."""
        self._building = True

    def _entry(self, traj) -> tuple[np.ndarray, bool]:
        # A trajectory drawn out of its pool while this batch was drawn still serves this batch.
        entry = self._slots.get(id(traj), self._leaving.get(id(traj)))
        if entry is None:
            raise KeyError(f"trajectory {traj.dataset} episode {traj.episode} is not in the crop processes' arena")
        return entry

    def submit(self, frames: np.ndarray, windows: list, offsets: np.ndarray) -> list[int]:
        """Start cropping `windows` [(trajectory from `enter`, (L,) frame indices)] with (B, L, 2, 2) offsets
        into `frames` (from `empty`); returns the busy workers for `wait`."""
        self._check()
        t, n = self.table, len(windows)
        for b, (traj, idx) in enumerate(windows):
            slots, wrist = self._entry(traj)
            t["slots"][b] = slots[idx]
            t["wrist"][b] = wrist
        t["offsets"][:n] = offsets
        step = -(-n // len(self._socks))
        busy = []
        for i, lo in enumerate(range(0, n, step)):
            self._send(i, pickle.dumps(("crop", self._keys[_address(frames)], self._table_key, lo, min(lo + step, n))))
            busy.append(i)
        return busy

    def wait(self, busy: list[int]) -> None:
        """Block until the workers of `submit` are done; then free what left during this batch."""
        errors = []
        for i in busy:
            try:
                data = self._socks[i].recv(MAX_MESSAGE)
            except OSError as e:
                errors.append(self._dead(i, e))
                continue
            if not data:
                errors.append(self._dead(i))
                continue
            reply = pickle.loads(data)
            if reply[0] != "ok":
                errors.append(f"crop worker pid {self._procs[i].pid} failed:\n{reply[1]}")
        if errors:
            self._broken = errors[0].splitlines()[0]
            raise RuntimeError("\n".join(errors))
        self._building = False
        for slots, _ in self._leaving.values():
            self._free.extend(slots.tolist())
        self._leaving = {}
        if self._unmap:
            self._send_all(pickle.dumps(("unmap", self._unmap)))
            self._unmap = []

    def close(self) -> None:
        """Close the sockets (the workers exit) and reap the workers."""
        for s in self._socks:
            s.close()
        for p in self._procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self._socks, self._procs = [], []


# ---------------------------------------------------------------------------------------- the worker
def _crop(blocks: dict, arena: tuple, frames_key: int, table_key: int, lo: int, hi: int) -> None:
    frames, table = blocks[frames_key][1]["a"], blocks[table_key][1]
    primary, wrist = arena
    for b in range(lo, hi):
        shift_crops(frames[b], (primary, wrist if table["wrist"][b] else None), table["slots"][b],
                    table["offsets"][b])


def serve(sock: socket.socket) -> None:
    """A worker's loop: map arena segments and arrays, unmap arrays, crop table rows, answer each crop."""
    blocks: dict[int, tuple[mmap.mmap, dict]] = {}
    segments: list[dict] = []
    arena = None
    while True:
        try:
            data, fds, _, _ = socket.recv_fds(sock, MAX_MESSAGE, 1)
        except ConnectionError:
            return
        if not data:
            return
        message = pickle.loads(data)
        if message[0] == "arena":
            arena = tuple(ArenaView(segments, v, message[1]) for v in VIEWS)
        elif message[0] in ("map", "segment"):
            _, key, layout, size = message
            mm = mmap.mmap(fds[0], size)
            os.close(fds[0])
            blocks[key] = (mm, _views(mm, layout))
            if message[0] == "segment":
                segments.append(blocks[key][1])
        elif message[0] == "unmap":
            for key in message[1]:
                mm, views = blocks.pop(key)
                views.clear()
                try:
                    mm.close()
                except BufferError:  # a view still alive somewhere: the mapping goes with it
                    pass
        else:
            try:
                _crop(blocks, arena, *message[1:])
                reply = ("ok",)
            except Exception:  # noqa: BLE001 - sent to the loader, which raises it
                reply = ("error", traceback.format_exc())
            sock.send(pickle.dumps(reply))


if __name__ == "__main__":
    serve(socket.socket(fileno=int(sys.argv[1])))
