"""Many payloads of one type decoded at once with numpy: the replay's fast path.

``VehicleState.from_bytes`` costs about as much per state as a third of a controller step; over
a whole recording the states of one run share their layout (same frame ids, so the same length
and offsets), which lets one ``np.frombuffer`` read every number. The result must be exactly
what dp-service's ``VehicleState.from_bytes`` gives for each payload, value for value, so the
arithmetic below repeats its operations in the same order (IEEE operations on numpy float64
round as Python floats do); any payload off the common layout, or one the strict decoder would
reject or handle specially (bad header, negative stamp, non-finite value, quaternion to
normalise or far from unit, non-zero covariance), goes through ``from_bytes`` itself. The tests
check the equivalence on every reference recording and on perturbed payloads.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from interfaces.cdr import ENCAPSULATION_HEADER, HEADER_SIZE
from interfaces.errors import EncodingError
from interfaces.layouts import ODOMETRY, STAMP_AT, STRINGS_AT, WRENCH
from interfaces.messages import VehicleState, Wrench

__all__ = ["StateArrays", "decode_state_arrays", "decode_states", "decode_wrench_taus"]

_UNIT_EPS: Final = 4e-15
"""As interfaces.validation.UNIT_EPS: |q.q - 1| up to this is unit and left as it is."""
_F: Final = ODOMETRY.floats
_POSITION: Final = _F["pose.pose.position"]
_ORIENTATION: Final = _F.at("pose.pose.orientation")
_NU: Final = slice(_F.at("twist.twist.linear"), _F["twist.twist.angular"].stop)
_NS: Final = 1_000_000_000
_ZERO_COVARIANCE: Final = VehicleState(
    stamp_ns=0, eta=np.array([0.0, 0, 0, 1, 0, 0, 0]), nu=np.zeros(6)
).pose_covariance
"""The shared, read-only zero covariance a decoded VehicleState carries when it is all zero."""


def _float_offset(data: bytes, n_strings: int) -> int | None:
    """Byte offset of the float64 block after the header, stamp and ``n_strings`` strings."""
    off = STRINGS_AT
    for _ in range(n_strings):
        off += -off % 4
        if off + 4 > len(data):
            return None
        (size,) = struct.unpack_from("<I", data, off)
        off += 4 + size
    return off + (-(off - HEADER_SIZE) % 8)


def _uniform(payloads: Sequence[bytes], n_strings: int, n_floats: int) -> tuple[
    npt.NDArray[np.uint8], int, npt.NDArray[np.bool_]] | None:  # fmt: skip
    """(rows of bytes, float offset, rows on the first payload's layout) or None."""
    first = payloads[0]
    f_off = _float_offset(first, n_strings)
    if f_off is None or f_off + 8 * n_floats != len(first):
        return None
    length = len(first)
    same_len = np.fromiter(map(len, payloads), dtype=np.int64, count=len(payloads)) == length
    if same_len.all():  # the usual case: one copy-free view of the joined bytes
        rows = np.frombuffer(b"".join(payloads), dtype=np.uint8).reshape(-1, length)
    else:
        rows = np.zeros((len(payloads), length), dtype=np.uint8)
        idx = np.nonzero(same_len)[0]
        if len(idx):
            joined = b"".join(payloads[i] for i in idx.tolist())
            rows[idx] = np.frombuffer(joined, dtype=np.uint8).reshape(-1, length)
    prefix = np.frombuffer(ENCAPSULATION_HEADER, dtype=np.uint8)
    strings = np.frombuffer(first[STRINGS_AT:f_off], dtype=np.uint8)
    ok = (same_len & (rows[:, :HEADER_SIZE] == prefix).all(axis=1)
          & (rows[:, STRINGS_AT:f_off] == strings).all(axis=1))  # fmt: skip
    return rows, f_off, ok


def _stamps(rows: npt.NDArray[np.uint8]) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.bool_]]:
    sec = rows[:, STAMP_AT : STAMP_AT + 4].copy().view("<i4")[:, 0].astype(np.int64)
    nanosec = rows[:, STAMP_AT + 4 : STAMP_AT + 8].copy().view("<u4")[:, 0].astype(np.int64)
    return sec * _NS + nanosec, (sec >= 0) & (nanosec < _NS)


def decode_states(payloads: Sequence[bytes]) -> list[VehicleState | EncodingError]:
    """Each payload as ``VehicleState.from_bytes`` decodes it, or the EncodingError it raises."""
    return decode_state_arrays(payloads).states()


@dataclass(frozen=True, slots=True)
class StateArrays:
    """Decoded states as arrays, row i the i-th payload.

    Attributes:
        stamp_ns: (N,) header stamps, ns; eta (N, 7) [x, y, z, qw, qx, qy, qz] NED, m and unit
            quaternion; nu (N, 6) body velocities, m/s and rad/s; all read-only. Rows that did
            not decode hold 0.
        valid: (N,) the payload decodes (its values are in the rows).
        slow: the payloads off the common layout, by row: the VehicleState ``from_bytes``
            gives, or the EncodingError it raises.
        frame_id, child_frame_id: the common layout's frame ids ("" when no row is on it).
    """

    stamp_ns: npt.NDArray[np.int64]
    eta: npt.NDArray[np.float64]
    nu: npt.NDArray[np.float64]
    valid: npt.NDArray[np.bool_]
    slow: dict[int, VehicleState | EncodingError]
    frame_id: str = ""
    child_frame_id: str = ""

    def states(self) -> list[VehicleState | EncodingError]:
        """Each row as the VehicleState ``from_bytes`` gives (or its EncodingError)."""
        trusted = VehicleState._trusted  # the decoders' constructor: checked, read-only values
        eta, nu, slow = self.eta, self.nu, self.slow
        f, c = self.frame_id, self.child_frame_id
        z = _ZERO_COVARIANCE
        return [slow[i] if i in slow else trusted(s, eta[i], nu[i], f, c, z, z)
                for i, s in enumerate(self.stamp_ns.tolist())]  # fmt: skip


def decode_state_arrays(payloads: Sequence[bytes]) -> StateArrays:
    """The payloads decoded as ``VehicleState.from_bytes`` decodes each, as arrays."""
    n = len(payloads)
    if not n:
        return _slow_arrays(payloads, np.zeros(0, dtype=bool))
    layout = _uniform(payloads, len(ODOMETRY.strings), _F.size)
    if layout is None:
        return _slow_arrays(payloads, np.zeros(n, dtype=bool))
    rows, f_off, ok = layout
    stamps, stamp_ok = _stamps(rows)
    v = rows[:, f_off:].copy().view("<f8")
    finite = np.isfinite(v).all(axis=1)
    o = _ORIENTATION
    x, y, z, w = v[:, o], v[:, o + 1], v[:, o + 2], v[:, o + 3]
    n2 = x * x + y * y + z * z + w * w  # the order of messages._wire_quaternion
    unit = np.abs(n2 - 1.0) <= _UNIT_EPS
    zero_cov = np.ones(n, dtype=bool)
    for run in ODOMETRY.zero_runs:
        zero_cov &= ~(v[:, _F[run]] != 0.0).any(axis=1)
    fast = ok & stamp_ok & finite & unit & zero_cov
    first = _slow_state(payloads[int(np.argmax(fast))]) if fast.any() else None
    if not isinstance(first, VehicleState):
        return _slow_arrays(payloads, np.zeros(n, dtype=bool))
    eta = np.empty((n, 7))
    eta[:, 0:3] = v[:, _POSITION]
    eta[:, 3], eta[:, 4], eta[:, 5], eta[:, 6] = w, x, y, z
    nu = np.ascontiguousarray(v[:, _NU])
    return _slow_arrays(payloads, fast, stamps, eta, nu, first.frame_id, first.child_frame_id)


def _slow_arrays(payloads: Sequence[bytes], fast: npt.NDArray[np.bool_],
                 stamps: npt.NDArray[np.int64] | None = None,
                 eta: npt.NDArray[np.float64] | None = None,
                 nu: npt.NDArray[np.float64] | None = None,
                 frame_id: str = "", child_frame_id: str = "") -> StateArrays:  # fmt: skip
    """The arrays with every row not in ``fast`` decoded by ``from_bytes``."""
    n = len(payloads)
    stamps = np.zeros(n, dtype=np.int64) if stamps is None else stamps
    eta = np.zeros((n, 7)) if eta is None else eta
    nu = np.zeros((n, 6)) if nu is None else nu
    valid = fast.copy()
    slow: dict[int, VehicleState | EncodingError] = {}
    for i in np.nonzero(~fast)[0].tolist():
        st = slow[i] = _slow_state(payloads[i])
        if isinstance(st, VehicleState):
            stamps[i], eta[i], nu[i], valid[i] = st.stamp_ns, st.eta, st.nu, True
        else:
            stamps[i], eta[i], nu[i] = 0, 0.0, 0.0
    for a in (stamps, eta, nu, valid):
        a.flags.writeable = False
    return StateArrays(stamps, eta, nu, valid, slow, frame_id, child_frame_id)


def _slow_state(data: bytes) -> VehicleState | EncodingError:
    try:
        return VehicleState.from_bytes(data)
    except EncodingError as e:
        return e


def decode_wrench_taus(
    payloads: Sequence[bytes],
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64], int]:
    """(stamps (M,), tau (M, 6), rejected) of the payloads ``Wrench.from_bytes`` accepts."""
    if not payloads:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 6)), 0
    layout = _uniform(payloads, len(WRENCH.strings), WRENCH.floats.size)
    if layout is None:
        fast = np.zeros(len(payloads), dtype=bool)
        stamps, tau = np.zeros(len(payloads), dtype=np.int64), np.zeros((len(payloads), 6))
    else:
        rows, f_off, ok = layout
        stamps, stamp_ok = _stamps(rows)
        tau = rows[:, f_off:].copy().view("<f8")
        fast = ok & stamp_ok & np.isfinite(tau).all(axis=1)
        if fast.any():  # the common frame id must itself be valid
            try:
                Wrench.from_bytes(payloads[int(np.argmax(fast))])
            except EncodingError:
                fast[:] = False
    keep = fast.copy()
    rejected = 0
    for i in np.nonzero(~fast)[0].tolist():
        try:
            wr = Wrench.from_bytes(payloads[i])
        except EncodingError:
            rejected += 1
            continue
        stamps[i] = wr.stamp_ns
        tau[i] = wr.tau
        keep[i] = True
    return stamps[keep], tau[keep], rejected
