"""A run of MCAP Message records indexed in one compiled call (``recordings.mcap_scan``'s fast
path).

A chunk of a recording is mostly Message records: opcode 0x05, length (u64), then channel id
(u16), sequence (u32), log time and publish time (u64 each) and the data. Walking them one by one
in Python costs more than everything replay does with them; ``message_run`` walks them compiled
and returns where each one's fields are, stopping at the first record that is not a Message or
does not fit (``mcap_scan`` then reads that one itself, with its checks and its error messages).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from numba import njit

__all__ = ["message_run", "warm"]

_MESSAGE_OP = 0x05
_MIN_RECORD = 9 + 22
"""Opcode and length, then a Message's fixed fields: the smallest Message record, bytes."""


@njit(cache=True)
def _u64(buf: bytes, at: int) -> np.uint64:  # pragma: no cover - compiled
    v = np.uint64(0)
    for i in range(8):
        v |= np.uint64(buf[at + i]) << np.uint64(8 * i)
    return v


@njit(cache=True)
def message_run(  # pragma: no cover - compiled
    buf: bytes, off: int, end: int
) -> tuple[int, npt.NDArray[np.int64], npt.NDArray[np.uint64]]:
    """The Message records from byte ``off`` of ``buf`` on, up to ``end``.

    Returns:
        (stop, rows, times): where the first record not taken starts (``end``, or a record of
        another opcode, or one whose length does not fit); rows (n, 3) int64: channel id, data
        start, data end; times (n, 2) uint64: log time, publish time, ns.
    """
    cap = max(0, (end - off) // _MIN_RECORD)
    rows = np.empty((cap, 3), dtype=np.int64)
    times = np.empty((cap, 2), dtype=np.uint64)
    k = 0
    while off + 9 <= end and buf[off] == _MESSAGE_OP:
        length = _u64(buf, off + 1)
        body = off + 9
        if length < np.uint64(22) or length > np.uint64(end - body):
            break
        nxt = body + int(length)
        rows[k, 0] = np.int64(buf[body]) | (np.int64(buf[body + 1]) << 8)
        rows[k, 1] = body + 22
        rows[k, 2] = nxt
        times[k, 0] = _u64(buf, body + 6)
        times[k, 1] = _u64(buf, body + 14)
        k += 1
        off = nxt
    return off, rows[:k], times[:k]


def warm() -> None:
    """Compile (or load from the on-disk cache) ``message_run`` now."""
    rec = bytes([_MESSAGE_OP]) + (23).to_bytes(8, "little") + bytes(22) + b"x"
    message_run(rec, 0, len(rec))
