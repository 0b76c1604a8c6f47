"""Array aliases and the one place where arrays entering the project are checked.

Everything inside the math cores assumes float64 arrays of the documented shape; these helpers
convert and check exactly once, at the boundary (decode, config load, public functions).
"""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
import numpy.typing as npt

__all__ = ["Mat3", "Mat6", "Vec", "Vec3", "Vec6", "as_matrix", "as_vector"]

Vec: TypeAlias = npt.NDArray[np.float64]
"""A 1-D float64 array; the docstring of each use states its length, unit and frame."""
Vec3: TypeAlias = npt.NDArray[np.float64]
Vec6: TypeAlias = npt.NDArray[np.float64]
Mat3: TypeAlias = npt.NDArray[np.float64]
Mat6: TypeAlias = npt.NDArray[np.float64]


def as_vector(x: object, n: int, name: str, *, finite: bool = True) -> Vec:
    """Return ``x`` as a new read-only-safe float64 vector of length ``n``.

    Raises:
        ValueError: naming ``name`` when the shape is not (n,) or a value is not finite.
    """
    try:
        arr = np.array(x, dtype=np.float64)
    except (TypeError, ValueError):
        msg = f"{name}: expected {n} numbers, got {type(x).__name__} {x!r:.80}"
        raise ValueError(msg) from None
    if arr.shape != (n,):
        msg = f"{name}: expected shape ({n},), got {arr.shape}"
        raise ValueError(msg)
    if finite and not np.isfinite(arr).all():
        msg = f"{name}: expected finite numbers, got {arr.tolist()}"
        raise ValueError(msg)
    return arr


def as_matrix(x: object, shape: tuple[int, int], name: str) -> npt.NDArray[np.float64]:
    """Return ``x`` as a new finite float64 matrix of ``shape``, or raise ValueError naming it."""
    try:
        arr = np.array(x, dtype=np.float64)
    except (TypeError, ValueError):
        msg = f"{name}: expected a {shape[0]}x{shape[1]} matrix of numbers, got {x!r:.80}"
        raise ValueError(msg) from None
    if arr.shape != shape:
        msg = f"{name}: expected shape {shape}, got {arr.shape}"
        raise ValueError(msg)
    if not np.isfinite(arr).all():
        msg = f"{name}: expected finite numbers"
        raise ValueError(msg)
    return arr
