"""Exceptions shared by every dp-hil package; each subclasses a builtin.

Also the machine-readable reasons a payload is rejected for, and the counter services keep of them
(published in the controller status as parallel ``reject_reasons`` / ``reject_counts`` arrays).
"""

from __future__ import annotations

import tomllib
from enum import StrEnum
from pathlib import Path
from typing import Any

__all__ = ["ConfigError", "EncodingError", "RejectCounter", "RejectReason", "load_toml"]


class ConfigError(ValueError):
    """A configuration file or object is missing a field, has a wrong type or an impossible value.

    The message names the file (when there is one), the field, what was expected and what was given.
    """


class RejectReason(StrEnum):
    """Why a payload was rejected; the value is the stable, machine-readable spelling."""

    TRUNCATED = "truncated"
    """Fewer bytes than the message's structure needs (including a length running past the end)."""
    TOO_LONG = "too_long"
    """More bytes after the message than the up-to-3 trailing padding bytes a serializer may add."""
    BAD_PADDING = "bad_padding"
    """Trailing padding bytes that are not zero, or disagree with the header's padding count."""
    BAD_HEADER = "bad_header"
    """The 4-byte encapsulation header is not little-endian plain CDR (00 01 00 0p, p <= 3)."""
    WRONG_TYPE = "wrong_type"
    """The payload is a complete, valid message of another dp-hil type."""
    BAD_STRING = "bad_string"
    """A string that is not valid UTF-8, lacks its NUL terminator or holds an embedded NUL."""
    NON_FINITE = "non_finite"
    """A NaN or infinite floating-point number."""
    BAD_QUATERNION = "bad_quaternion"
    """A quaternion whose norm is farther from 1 than QUAT_NORM_TOLERANCE."""
    BAD_VALUE = "bad_value"
    """Any other value outside its domain (a bool not 0/1, nanosec >= 1e9, mismatched arrays)."""


class EncodingError(ValueError):
    """A payload could not be encoded or decoded (truncated, too long, wrong type, non-finite, ...).

    Attributes:
        reason: why, machine-readable (count it with a RejectCounter).
    """

    reason: RejectReason

    def __init__(self, message: str, *, reason: RejectReason = RejectReason.BAD_VALUE) -> None:
        super().__init__(message)
        self.reason = RejectReason(reason)

    def __reduce__(self) -> tuple[object, ...]:
        # Keeps the keyword-only reason across pickling (multiprocessing, logging handlers).
        return (_rebuild_encoding_error, (str(self), self.reason.value))


def _rebuild_encoding_error(message: str, reason: str) -> EncodingError:
    return EncodingError(message, reason=RejectReason(reason))


class RejectCounter:
    """Counts rejected payloads by reason (a RejectReason or a service's own lowercase string).

    Not thread-safe: keep one per receive loop.
    """

    __slots__ = ("_counts", "_total")

    def __init__(self) -> None:
        self._counts: dict[str, int] = {}
        self._total = 0

    def add(self, reason: str, n: int = 1) -> None:
        """Count ``n`` (>= 1) more rejections for ``reason``."""
        if not isinstance(reason, str) or not reason:
            msg = f"reason: expected a non-empty str or RejectReason, got {reason!r}"
            raise ValueError(msg)
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            msg = f"n: expected an int >= 1, got {n!r}"
            raise ValueError(msg)
        key = str(reason)  # a RejectReason member counts under its value
        self._counts[key] = self._counts.get(key, 0) + n
        self._total += n

    def count(self, reason: str) -> int:
        """Rejections counted so far for ``reason`` (0 if none)."""
        return self._counts.get(str(reason), 0)

    @property
    def total(self) -> int:
        """Rejections counted so far over all reasons."""
        return self._total

    def as_lists(self) -> tuple[list[str], list[int]]:
        """(reasons, counts) as parallel lists sorted by reason, for ControllerStatus."""
        reasons = sorted(self._counts)
        return reasons, [self._counts[r] for r in reasons]

    def __repr__(self) -> str:
        return f"RejectCounter(total={self._total}, counts={dict(sorted(self._counts.items()))})"


def load_toml(path: str | Path, what: str, hint: str = "") -> dict[str, Any]:
    """Parse a TOML file; ConfigError naming the file if it is missing or not valid TOML.

    ``what`` names the kind of file in the message ("vehicle file"); ``hint`` follows a
    not-found message (e.g. the built-in names).
    """
    p = Path(path)
    try:
        with p.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        msg = f"{p}: {what} not found{f' ({hint})' if hint else ''}"
        raise ConfigError(msg) from None
    except IsADirectoryError:
        msg = f"{p}: expected a {what}, got a directory"
        raise ConfigError(msg) from None
    except tomllib.TOMLDecodeError as e:
        msg = f"{p}: not valid TOML: {e}"
        raise ConfigError(msg) from None
