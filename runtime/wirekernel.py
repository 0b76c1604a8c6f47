"""The two hot messages' fixed CDR layouts as numba functions, for the services' compiled paths.

plant-service's lockstep step (wrench in, state out) and dp-service's answer (state in, wrench
out) each run as one compiled call from the payload bytes to the reply's bytes
(``plant_service.kernel.lockstep_period``, ``dp_service.kernel.answer_odometry``): on a Zenoh
callback thread every Python-level operation costs about a microsecond, and the codecs, the
conversions to arrays and back and the loop's checks were most of each service's share of a
1 kHz loop.

These functions know only the layouts ``interfaces.messages`` uses on its own one-call path
(``_ODOMETRY_FIXED``, ``_WRENCH_FIXED``: the default frame ids, zero covariances). A reader
answers "not this layout" for anything else (another frame id, a bad header or stamp, a
non-finite value, a nonzero covariance) and the caller then takes the Python path, which accepts
what is valid and names what is not; a writer answers "cannot" where ``pack_state`` and
``pack_wrench`` would leave their one-call path. So the compiled path never decides a rejection
and never writes bytes the Python codecs would not.

The byte offsets are literals here, written from the declarations of ``interfaces.layouts``
(``python -m runtime.codegen``; a test checks they are current): numba freezes global values
into its on-disk cache, and a literal changes this file, which is what invalidates the cache.
``warm()``, which every service calls before its first message, checks them against the
declarations and the constants against ``interfaces.messages``' own. numba's cache notices a
change only in a function's own file, so the compiled calls elsewhere that use these functions
check themselves against the Python codecs when they are loaded (``refresh``) and are recompiled
if they differ.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from numba import njit

__all__ = [
    "ODOMETRY_SIZE",
    "WRENCH_SIZE",
    "check_constants",
    "odometry_bytes",
    "odometry_values",
    "refresh",
    "warm",
    "wrench_bytes",
    "wrench_values",
]

log = logging.getLogger("dp-hil")

_U8 = npt.NDArray[np.uint8]
_F64 = npt.NDArray[np.float64]

HEADER = np.array([0, 1, 0, 0], dtype=np.uint8)
"""CDR little-endian encapsulation header."""
NS_PER_S = 1_000_000_000
MAX_STAMP_NS = (2**31 - 1) * NS_PER_S + NS_PER_S - 1
UNIT_EPS = 4e-15
"""|q|^2 within this of 1: taken as unit without normalising (``interfaces.validation``)."""

# The default-frame layouts (interfaces.layouts): the offsets of the pose, the first covariance,
# the twist and the second covariance of an Odometry, of the force of a WrenchStamped, of the
# bytes after the stamp (string lengths, strings, NULs, padding).
# BEGIN layouts: written by `python -m runtime.codegen` from interfaces.layouts
ODOMETRY_SIZE = 724
ODOMETRY_BLOB = np.frombuffer(
    b"\x04\x00\x00\x00ned\x00\x0e\x00\x00\x00base_link_frd\x00\x00\x00\x00\x00\x00\x00",
    dtype=np.uint8,
)
_ODOM_POSE, _ODOM_COV1, _ODOM_TWIST, _ODOM_COV2 = 44, 100, 388, 436
WRENCH_SIZE = 84
WRENCH_BLOB = np.frombuffer(
    b"\x0e\x00\x00\x00base_link_frd\x00\x00\x00\x00\x00\x00\x00",
    dtype=np.uint8,
)
_WRENCH_TAU = 36
_BLOB_AT = 12
# END layouts


@njit(cache=True)
def _prefix_matches(data: bytes, size: int, blob: _U8) -> bool:  # pragma: no cover - compiled
    if len(data) != size:
        return False
    for i in range(4):
        if data[i] != HEADER[i]:
            return False
    for i in range(blob.size):  # noqa: SIM110 - numba: no generators
        if data[_BLOB_AT + i] != blob[i]:
            return False
    return True


@njit(cache=True)
def _stamp(data: bytes) -> int:  # pragma: no cover - compiled
    """header.stamp in ns, or -1 when sec < 0 or nanosec >= 1e9 (as the decoders reject)."""
    sec = data[4] | (data[5] << 8) | (data[6] << 16) | (data[7] << 24)
    nanosec = data[8] | (data[9] << 8) | (data[10] << 16) | (data[11] << 24)
    if sec >= 2**31 or nanosec >= NS_PER_S:
        return -1
    return sec * NS_PER_S + nanosec


@njit(cache=True)
def _read(data: bytes, at: int, out: _F64, first: int, n: int) -> bool:  # pragma: no cover
    """out[first:first + n] = n float64 at byte ``at``; False if one is not finite."""
    raw = out.view(np.uint8)
    base = 8 * first
    for i in range(8 * n):
        raw[base + i] = data[at + i]
    for i in range(first, first + n):
        v = out[i]
        if v - v != 0.0:
            return False
    return True


@njit(cache=True)
def _zeros(data: bytes, start: int, stop: int) -> bool:  # pragma: no cover - compiled
    for i in range(start, stop):  # noqa: SIM110 - numba: no generators
        if data[i] != 0:
            return False
    return True


@njit(cache=True)
def _write_prefix(out: _U8, stamp_ns: int, blob: _U8) -> None:  # pragma: no cover - compiled
    for i in range(4):
        out[i] = HEADER[i]
    sec, nanosec = stamp_ns // NS_PER_S, stamp_ns % NS_PER_S
    for i in range(4):
        out[4 + i] = (sec >> (8 * i)) & 0xFF
        out[8 + i] = (nanosec >> (8 * i)) & 0xFF
    for i in range(blob.size):
        out[_BLOB_AT + i] = blob[i]


@njit(cache=True)
def _write(out: _U8, at: int, values: _F64) -> None:  # pragma: no cover - compiled
    raw = values.view(np.uint8)
    for i in range(raw.size):
        out[at + i] = raw[i]


@njit(cache=True)
def odometry_values(data: bytes) -> tuple[int, _F64]:  # pragma: no cover - compiled
    """(stamp_ns, [x, y, z, qw, qx, qy, qz, u, v, w, p, q, r]) of an Odometry payload in the
    fixed layout, the quaternion as it is on the wire (reordered scalar first, not normalised);
    stamp -1 when the payload is not in that layout or not valid in it."""
    v = np.empty(13)
    wire = np.empty(13)  # wire order: x y z qx qy qz qw | u v w p q r
    if not _prefix_matches(data, ODOMETRY_SIZE, ODOMETRY_BLOB):
        return -1, v
    stamp = _stamp(data)
    if (stamp < 0 or not _read(data, _ODOM_POSE, wire, 0, 7)
            or not _read(data, _ODOM_TWIST, wire, 7, 6)
            or not _zeros(data, _ODOM_COV1, _ODOM_TWIST)
            or not _zeros(data, _ODOM_COV2, ODOMETRY_SIZE)):  # fmt: skip
        return -1, v
    v[0], v[1], v[2] = wire[0], wire[1], wire[2]
    v[3], v[4], v[5], v[6] = wire[6], wire[3], wire[4], wire[5]
    v[7:] = wire[7:]
    return stamp, v


@njit(cache=True)
def odometry_bytes(stamp_ns: int, x: _F64) -> _U8:  # pragma: no cover - compiled
    """The Odometry payload of state x = [p (3), q scalar first (4), nu (6)], as ``pack_state``
    writes it on its one-call path; an empty array where it would not take that path (a stamp
    outside 0..MAX_STAMP_NS, a non-finite value, |q|^2 further than UNIT_EPS from 1)."""
    out = np.zeros(ODOMETRY_SIZE, dtype=np.uint8)
    total = x[0] + x[1] + x[2] + x[7] + x[8] + x[9] + x[10] + x[11] + x[12]
    w, qx, qy, qz = x[3], x[4], x[5], x[6]
    if (not 0 <= stamp_ns <= MAX_STAMP_NS or total - total != 0.0
            or not abs(w * w + qx * qx + qy * qy + qz * qz - 1.0) <= UNIT_EPS):  # fmt: skip
        return np.zeros(0, dtype=np.uint8)
    _write_prefix(out, stamp_ns, ODOMETRY_BLOB)
    pose = np.array([x[0], x[1], x[2], qx, qy, qz, w])
    _write(out, _ODOM_POSE, pose)
    _write(out, _ODOM_TWIST, x[7:13].copy())
    return out


@njit(cache=True)
def wrench_values(data: bytes) -> tuple[int, _F64]:  # pragma: no cover - compiled
    """(stamp_ns, tau (6)) of a WrenchStamped payload in the fixed layout; stamp -1 otherwise."""
    tau = np.empty(6)
    if not _prefix_matches(data, WRENCH_SIZE, WRENCH_BLOB):
        return -1, tau
    stamp = _stamp(data)
    if stamp < 0 or not _read(data, _WRENCH_TAU, tau, 0, 6):
        return -1, tau
    return stamp, tau


@njit(cache=True)
def wrench_bytes(stamp_ns: int, tau: _F64) -> _U8:  # pragma: no cover - compiled
    """The WrenchStamped payload of tau (6), as ``pack_wrench`` writes it on its one-call path;
    an empty array where it would not take that path (a bad stamp, a non-finite sum)."""
    total = 0.0
    for i in range(6):
        total += tau[i]
    if not 0 <= stamp_ns <= MAX_STAMP_NS or total - total != 0.0:
        return np.zeros(0, dtype=np.uint8)
    out = np.empty(WRENCH_SIZE, dtype=np.uint8)
    _write_prefix(out, stamp_ns, WRENCH_BLOB)
    _write(out, _WRENCH_TAU, tau.copy())
    return out


def check_constants() -> None:
    """Raise RuntimeError unless the literals here are ``interfaces.layouts``' declarations and
    the constants ``interfaces.validation``'s and ``interfaces.cdr``'s."""
    from interfaces import cdr, validation
    from runtime import codegen

    if codegen.literal_block(Path(__file__).read_text()) != codegen.wirekernel_literals():
        msg = ("runtime/wirekernel.py: the layout literals differ from interfaces.layouts: "
               "run `python -m runtime.codegen`")  # fmt: skip
        raise RuntimeError(msg)
    for name, mine, theirs in (("UNIT_EPS", UNIT_EPS, validation.UNIT_EPS),
                               ("MAX_STAMP_NS", MAX_STAMP_NS, cdr.MAX_STAMP_NS)):  # fmt: skip
        if mine != theirs:
            msg = f"runtime/wirekernel.py: {name} = {mine!r} differs from {theirs!r}: update it"
            raise RuntimeError(msg)


def refresh(dispatcher: Any, agrees: Callable[[], bool], what: str) -> None:
    """Make sure a compiled function that calls the readers or writers runs today's.

    numba's disk cache notices only changes in a function's own file: one in another file that
    calls into this one would keep its cached copy of them after this file changed. ``agrees``
    runs it on probe messages against the Python codecs; if they differ it is recompiled (which
    rewrites its cache too) and checked again.
    """
    if agrees():
        return
    log.warning("%s: the cached compiled code predates runtime/wirekernel.py: recompiling", what)
    dispatcher.recompile()
    if not agrees():
        msg = f"{what}: the compiled path disagrees with the Python codecs even after recompiling"
        raise RuntimeError(msg)


def warm() -> None:
    """Check the layouts and constants, and compile (or load) the readers and writers now."""
    check_constants()
    x = np.zeros(13)
    x[3] = 1.0
    odometry_values(odometry_bytes(0, x).tobytes())
    wrench_values(wrench_bytes(0, np.zeros(6)).tobytes())
