"""TFRecord framing and its CRCs, checked without TensorFlow.

A TFRecord file is a sequence of records, each (little-endian)

  uint64 length | uint32 masked crc32c(length) | data | uint32 masked crc32c(data)

with masked(c) = ((c >> 15) | (c << 17)) + 0xa282ead8 (mod 2**32). `parse_header` checks a record's
header, `data_ok` its data, `scan` a whole file (each record's byte offset, length and problem, if any).
The TFDS reader (`data_pipelines.source_tfds`) checks every record it reads; `seer-jax data verify`
scans whole files.

crc32c comes from `google_crc32c` (C, hardware instructions) where it is installed, else from numpy here:
the data is cut into equal lanes whose CRCs are computed side by side, then joined pairwise with the
linear map that appending zero bytes applies to a CRC register.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterator

import numpy as np

HEADER, FOOTER = 12, 4  # bytes around a record's data
_POLY, _MASK_DELTA, _M32 = 0x82F63B78, 0xA282EAD8, 0xFFFFFFFF
_LANES = 1024
BAD_DATA = "the data's CRC does not match (a corrupt byte in the record)"


def _make_table() -> np.ndarray:
    t = np.arange(256, dtype=np.uint32)
    for _ in range(8):
        t = np.where(t & 1, (t >> 1) ^ np.uint32(_POLY), t >> 1).astype(np.uint32)
    return t


_TABLE = _make_table()
_TABLE_LIST = _TABLE.tolist()
_BITS = np.arange(32, dtype=np.uint32)


def _bytewise(crc: int, data) -> int:
    table = _TABLE_LIST
    for b in data:
        crc = table[(crc ^ b) & 0xFF] ^ (crc >> 8)
    return crc


def _apply(op: np.ndarray, x: np.ndarray) -> np.ndarray:
    """A linear map on 32-bit registers (op[b]: the image of bit b) applied to each register of x."""
    bits = ((x[:, None] >> _BITS) & 1).astype(bool)
    return np.bitwise_xor.reduce(np.where(bits, op[None, :], np.uint32(0)), axis=1).astype(np.uint32)


def _append_zeros(n: int) -> np.ndarray:
    """The map a register undergoes when n zero bytes are fed to it."""
    one = np.uint32(1) << _BITS
    step = (_TABLE[one & 0xFF] ^ (one >> 8)).astype(np.uint32)
    out = one.copy()  # the identity
    while n:
        if n & 1:
            out = _apply(step, out)
        step, n = _apply(step, step), n >> 1
    return out


def crc32c_numpy(data: bytes) -> int:
    view = memoryview(data).cast("B")
    m = len(view) // _LANES
    if m < 64:
        return _bytewise(_M32, view) ^ _M32
    lanes = np.ascontiguousarray(np.frombuffer(view, np.uint8, count=_LANES * m).reshape(_LANES, m).T)
    reg = np.zeros(_LANES, np.uint32)
    reg[0] = _M32  # lane 0 carries the initial register; the others start at 0 (the CRC is affine)
    for column in lanes:
        reg = _TABLE[(reg ^ column) & 0xFF] ^ (reg >> 8)
    op = _append_zeros(m)
    while len(reg) > 1:  # join neighbours: crc(a || b) = zeros_|b|(crc(a)) ^ crc_0(b)
        reg = _apply(op, reg[0::2]) ^ reg[1::2]
        op = _apply(op, op)
    return _bytewise(int(reg[0]), view[_LANES * m:]) ^ _M32


try:
    from google_crc32c import value as crc32c  # type: ignore[import-not-found]
except ImportError:  # pragma: no cover - depends on the install
    crc32c = crc32c_numpy


def masked_crc(data: bytes) -> int:
    c = crc32c(data)
    return ((((c >> 15) | (c << 17)) & _M32) + _MASK_DELTA) & _M32


def parse_header(head: bytes, remaining: int) -> tuple[int, str]:
    """(data length, problem or "") of the header at the start of `head`, with `remaining` bytes left in
    the file from the header on."""
    if len(head) < HEADER:
        return 0, f"truncated record header ({len(head)} of {HEADER} bytes before the end of the file)"
    (n,) = struct.unpack("<Q", head[:8])
    if struct.unpack("<I", head[8:12])[0] != masked_crc(head[:8]):
        return n, ("the length field's CRC does not match: the header is corrupt, so this record and the ones "
                   "after it in the file cannot be located")
    if HEADER + n + FOOTER > remaining:
        return n, f"the file ends inside the record ({n} data bytes announced, {remaining} bytes left)"
    return n, ""


def data_ok(framed) -> bool:
    """Whether `framed` (a record's data followed by its 4 CRC bytes) matches its CRC."""
    if isinstance(framed, np.ndarray):  # from tf.numpy_function
        framed = framed.item()
    if len(framed) < FOOTER:
        return False
    return struct.unpack("<I", framed[-FOOTER:])[0] == masked_crc(memoryview(framed)[:-FOOTER])


def scan(path: str, size: int, open_fn: Callable = open) -> Iterator[tuple[int, bytes, str]]:
    """(offset of the record, its data, problem or "") of each record of a file of `size` bytes.

    A bad header ends the scan (its data is then b""): nothing after it can be framed."""
    with open_fn(path, "rb") as f:
        off = 0
        while off < size:
            f.seek(off)
            n, problem = parse_header(f.read(HEADER), size - off)
            if problem:
                yield off, b"", problem
                return
            framed = f.read(n + FOOTER)
            yield off, framed[:n], "" if data_ok(framed) else BAD_DATA
            off += HEADER + n + FOOTER
