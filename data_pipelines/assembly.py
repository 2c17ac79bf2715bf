"""Batch frames cropped by worker processes over shared memory (`DataConfig.assembly = "processes"`).

Most of the loader's host work is the random-shift crops: for every window, L frames of two views, each an
S x S crop of a padded decoded frame (`augment.shift_crops`). Threads (`assembly = "threads"`) share one
interpreter lock; worker processes hold none.

Memory: a trajectory that enters a window pool has its padded frames copied once into an anonymous shared
file (`os.memfd_create`), whose descriptor goes to every worker over a Unix socket. The batches' image
arrays are such files too, and so is a task table of B rows (trajectory, frame indices, crop offsets)
that the producer rewrites for every batch. Per batch, worker w gets rows [lo, hi) of the table in one
small message and answers when its crops are written; meanwhile the producer fills the batch's small
arrays itself. Nothing is named under /dev/shm, so a container's /dev/shm size does not bound the pool,
and nothing is left behind when a process dies: the kernel frees a file with its last mapping.

A trajectory that leaves its pool and a batch array the loader drops are unmapped from the workers once
the batch in progress is done; the loader's own mappings (and so the batches the consumer holds) stay.
Workers run `python -m data_pipelines.assembly FD`, import only numpy, and exit when their socket closes.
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

import numpy as np

from data_pipelines.augment import shift_crops

ALIGN = 64
MAX_MESSAGE = 1 << 16


def _layout(spec: dict) -> tuple[list, int]:
    """{name: (shape, dtype)} -> ([(name, shape, dtype str, byte offset)], total bytes), 64-byte aligned."""
    layout, offset = [], 0
    for name, (shape, dtype) in spec.items():
        dtype = np.dtype(dtype)
        shape = tuple(int(s) for s in shape)
        layout.append((name, shape, dtype.str, offset))
        offset += -(-int(np.prod(shape, dtype=np.int64)) * dtype.itemsize // ALIGN) * ALIGN
    return layout, max(offset, ALIGN)


def _views(mm: mmap.mmap, layout: list) -> dict[str, np.ndarray]:
    return {name: np.ndarray(shape, np.dtype(dt), buffer=mm, offset=off) for name, shape, dt, off in layout}


class CropProcesses:
    """`workers` processes that write the random-shift crops of a batch of B windows of L frames.

    Used from one thread (the loader's producer). `enter`/`leave` are a window pool's trajectory hooks,
    `empty`/`leave` an `ImageBuffers` allocator, `submit`/`wait` one batch's crops.
    """

    def __init__(self, workers: int, batch: int, length: int):
        if not hasattr(os, "memfd_create"):
            raise RuntimeError("data.assembly='processes' needs Linux (os.memfd_create); use data.assembly='threads'")
        self._next_key = 0
        self._keys: dict[int, int] = {}  # id(trajectory or array) -> key, for the objects mapped in the workers
        self._leaving: dict[int, int] = {}  # id -> key of what left since the last batch (lookups only)
        self._unmap: list[int] = []  # the keys of all that left: unmapped once the batch in progress is done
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
        self._table_key, self.table = self._map({"traj": ((batch,), np.int64),
                                                 "frames": ((batch, length), np.int32),
                                                 "offsets": ((batch, length, 2, 2), np.int32)})

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self._procs]

    def _map(self, spec: dict) -> tuple[int, dict[str, np.ndarray]]:
        layout, size = _layout(spec)
        fd = os.memfd_create("seer-jax-assembly", os.MFD_CLOEXEC)
        try:
            os.ftruncate(fd, size)
            mm = mmap.mmap(fd, size)
            key, self._next_key = self._next_key, self._next_key + 1
            self._send_all(pickle.dumps(("map", key, layout, size)), [fd])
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

    def empty(self, shape: tuple, dtype) -> np.ndarray:
        """A batch array in shared memory, mapped in every worker."""
        key, views = self._map({"a": (shape, dtype)})
        a = views["a"]
        self._keys[id(a)] = key
        return a

    def enter(self, traj):
        """`traj` with its padded views copied into shared memory, mapped in every worker."""
        names = [k for k in ("primary", "wrist") if getattr(traj, k) is not None]
        key, views = self._map({k: (getattr(traj, k).shape, np.uint8) for k in names})
        for k in names:
            np.copyto(views[k], getattr(traj, k))
        shared = dataclasses.replace(traj, **views)
        self._keys[id(shared)] = key
        return shared

    def leave(self, obj) -> None:
        """Unmap a trajectory from `enter` or an array from `empty` from the workers after the current batch."""
        key = self._keys.pop(id(obj), None)
        if key is not None:
            self._leaving[id(obj)] = key
            self._unmap.append(key)

    def _key(self, obj) -> int:
        # A trajectory drawn out of its pool while this batch was drawn still serves this batch.
        key = self._keys.get(id(obj), self._leaving.get(id(obj)))
        if key is None:
            raise KeyError(f"{type(obj).__name__} at {id(obj):#x} is not in the crop processes' shared memory")
        return key

    def submit(self, frames: np.ndarray, windows: list, offsets: np.ndarray) -> list[int]:
        """Start cropping `windows` [(trajectory from `enter`, (L,) frame indices)] with (B, L, 2, 2) offsets
        into `frames` (from `empty`); returns the busy workers for `wait`."""
        self._check()
        t, n = self.table, len(windows)
        for b, (traj, idx) in enumerate(windows):
            t["traj"][b] = self._key(traj)
            t["frames"][b] = idx
        t["offsets"][:n] = offsets
        step = -(-n // len(self._socks))
        busy = []
        for i, lo in enumerate(range(0, n, step)):
            self._send(i, pickle.dumps(("crop", self._key(frames), self._table_key, lo, min(lo + step, n))))
            busy.append(i)
        return busy

    def wait(self, busy: list[int]) -> None:
        """Block until the workers of `submit` are done; then unmap what left during this batch."""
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
        if self._unmap:
            self._send_all(pickle.dumps(("unmap", self._unmap)))
        self._leaving, self._unmap = {}, []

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
def _crop(blocks: dict, frames_key: int, table_key: int, lo: int, hi: int) -> None:
    frames, table = blocks[frames_key][1]["a"], blocks[table_key][1]
    for b in range(lo, hi):
        views = blocks[int(table["traj"][b])][1]
        shift_crops(frames[b], (views.get("primary"), views.get("wrist")), table["frames"][b], table["offsets"][b])


def serve(sock: socket.socket) -> None:
    """A worker's loop: map and unmap shared files, crop table rows, answer each crop message."""
    blocks: dict[int, tuple[mmap.mmap, dict]] = {}
    while True:
        try:
            data, fds, _, _ = socket.recv_fds(sock, MAX_MESSAGE, 1)
        except ConnectionError:
            return
        if not data:
            return
        message = pickle.loads(data)
        if message[0] == "map":
            _, key, layout, size = message
            mm = mmap.mmap(fds[0], size)
            os.close(fds[0])
            blocks[key] = (mm, _views(mm, layout))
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
                _crop(blocks, *message[1:])
                reply = ("ok",)
            except Exception:  # noqa: BLE001 - sent to the loader, which raises it
                reply = ("error", traceback.format_exc())
            sock.send(pickle.dumps(reply))


if __name__ == "__main__":
    serve(socket.socket(fileno=int(sys.argv[1])))
