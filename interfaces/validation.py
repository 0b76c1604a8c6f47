"""Checks of message fields on construction: each returns the checked value or raises
ValueError naming the field (``name``) and what was expected.

Arrays come back new, aligned, float64 and read-only; quaternions are normalised unless unit to
machine precision (UNIT_EPS), and refused beyond ``QUAT_NORM_TOLERANCE``. The limits every
input shares (run length, waits, rates) are here too: scenario files and command-line flags both
check against them.
"""

from __future__ import annotations

import math
import operator
import struct
from collections.abc import Sequence
from typing import Final

import numpy as np

from interfaces.arrays import Vec, as_vector
from interfaces.cdr import MAX_STAMP_NS, MAX_UINT64, encode_string

__all__ = [
    "MAX_DURATION_S",
    "MAX_RATE_HZ",
    "MAX_UINT32",
    "MAX_WAIT_S",
    "QUAT_NORM_TOLERANCE",
    "UNIT_EPS",
    "array",
    "finite",
    "flag",
    "flags",
    "floats",
    "frame",
    "integer",
    "pose7",
    "read_only",
    "sequence",
    "stamp",
    "uint32",
    "uint64",
    "vector",
]

MAX_DURATION_S: Final = 86_400.0
"""The longest run any command accepts, s (24 h): longer than any trial or soak of a DP
controller in one sitting, and short enough that what grows with a run stays bounded (with the
scenario files' ``MAX_STEPS``)."""
MAX_WAIT_S: Final = 86_400.0
"""The longest timeout or wait a flag accepts, s; Python's waits overflow past about 2.9e5 years,
and no wait of a run is meant to outlast the run itself."""
MAX_RATE_HZ: Final = 2000.0
"""The highest state (control) rate, Hz: the plant's RK4 and the loop's latency budget."""

QUAT_NORM_TOLERANCE: Final = 1e-3
"""A quaternion whose norm differs from 1 by more than this is rejected as far from unit."""
UNIT_EPS: Final = 4e-15
"""|q.q - 1| below this is unit to machine precision and left as is (exact round trips)."""


def array(values: Sequence[float]) -> Vec:
    """A new, aligned, read-only float64 array of ``values``.

    np.frombuffer of natively packed bytes: cheaper than np.array(...) plus clearing the
    writeable flag.
    """
    return np.frombuffer(struct.pack(f"={len(values)}d", *values))


def read_only(a: Vec) -> Vec:
    a.flags.writeable = False
    return a


def floats(x: object, n: int, name: str) -> list[float]:
    """``x`` as n finite Python floats; ValueError naming ``name`` otherwise."""
    if type(x) is np.ndarray and x.dtype == np.float64 and x.shape == (n,):
        values: list[float] = x.tolist()  # the common case, without a conversion
    else:
        values = as_vector(x, n, name, finite=False).tolist()
    total = sum(values)
    if total - total != 0.0 and not all(map(math.isfinite, values)):  # see FlatCodec.decode
        msg = f"{name}: expected finite numbers, got {values}"
        raise ValueError(msg)
    return values


def vector(x: object, n: int, name: str) -> Vec:
    return array(floats(x, n, name))


def sequence(x: object, name: str) -> Vec:
    try:
        n = len(x)  # type: ignore[arg-type]
    except TypeError:
        msg = f"{name}: expected a 1-D sequence of numbers, got {type(x).__name__}"
        raise ValueError(msg) from None
    return vector(x, n, name)


def integer(x: object, name: str, what: str) -> int:
    if type(x) is int:
        return x
    if isinstance(x, bool | np.bool_):
        msg = f"{name}: expected an int{what}, got bool {x!r}"
        raise ValueError(msg)
    try:
        return operator.index(x)  # type: ignore[arg-type]
    except TypeError:
        msg = f"{name}: expected an int{what}, got {type(x).__name__} {x!r:.40}"
        raise ValueError(msg) from None


def stamp(x: object, name: str) -> int:
    v = integer(x, name, " of ns")
    if not 0 <= v <= MAX_STAMP_NS:
        msg = f"{name}: expected 0..{MAX_STAMP_NS} ns (builtin_interfaces/Time), got {v}"
        raise ValueError(msg)
    return v


def uint64(x: object, name: str) -> int:
    v = integer(x, name, "")
    if not 0 <= v <= MAX_UINT64:
        msg = f"{name}: expected 0..2**64-1 (uint64), got {v}"
        raise ValueError(msg)
    return v


MAX_UINT32: Final = 2**32 - 1


def uint32(x: object, name: str) -> int:
    v = integer(x, name, "")
    if not 0 <= v <= MAX_UINT32:
        msg = f"{name}: expected 0..2**32-1 (uint32), got {v}"
        raise ValueError(msg)
    return v


def finite(x: object, name: str) -> float:
    if type(x) is not float:
        if isinstance(x, bool | np.bool_):
            msg = f"{name}: expected a number, got bool {x!r}"
            raise ValueError(msg)
        try:
            x = float(x)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            msg = f"{name}: expected a number, got {type(x).__name__} {x!r:.40}"
            raise ValueError(msg) from None
    if not math.isfinite(x):
        msg = f"{name}: expected a finite number, got {x}"
        raise ValueError(msg)
    return x


def flag(x: object, name: str) -> bool:
    if type(x) is bool:
        return x
    if not isinstance(x, np.bool_):
        msg = f"{name}: expected a bool, got {type(x).__name__} {x!r:.40}"
        raise ValueError(msg)
    return bool(x)


def flags(x: object, n: int | None, name: str) -> tuple[bool, ...]:
    if type(x) is tuple and (n is None or len(x) == n) and all(type(v) is bool for v in x):
        return x
    try:
        items = list(x)  # type: ignore[call-overload]
    except TypeError:
        msg = f"{name}: expected a sequence of bool, got {type(x).__name__}"
        raise ValueError(msg) from None
    if n is not None and len(items) != n:
        msg = f"{name}: expected {n} bools, got {len(items)}"
        raise ValueError(msg)
    return tuple(flag(v, f"{name}[{i}]") for i, v in enumerate(items))


def frame(x: object, name: str) -> str:
    if type(x) is str and x.isascii() and "\x00" not in x:
        return x
    encode_string(x, name)  # type: ignore[arg-type]  # raises ValueError naming the field
    return str(x)


def pose7(x: object, name: str) -> Vec:
    """[x, y, z, qw, qx, qy, qz] checked, quaternion normalised unless unit, read-only."""
    v = floats(x, 7, name)
    w, qx, qy, qz = v[3], v[4], v[5], v[6]
    n2 = w * w + qx * qx + qy * qy + qz * qz
    if abs(n2 - 1.0) > UNIT_EPS:
        n = math.sqrt(n2)
        if abs(n - 1.0) > QUAT_NORM_TOLERANCE:
            msg = (
                f"{name}[3:7] (quaternion): expected a unit quaternion [w, x, y, z] (norm within "
                f"{QUAT_NORM_TOLERANCE} of 1), got norm {n:.6g}"
            )
            raise ValueError(msg)
        v[3:] = [w / n, qx / n, qy / n, qz / n]
    return array(v)
