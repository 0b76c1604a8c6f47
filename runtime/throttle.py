"""Logging of repeated events (rejections, operator inputs) that a flood cannot turn into a flood
of log lines."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

__all__ = ["ThrottledLog"]


class ThrottledLog:
    """Logs the first ``burst`` messages in full, then at most one summary line per ``every_s``.

    The summary says how many were suppressed since the last line; counting never stops (the
    RejectCounter in the status message is the complete record).
    """

    def __init__(self, logger: logging.Logger, *, burst: int = 10, every_s: float = 1.0,
                 now: Callable[[], float] = time.monotonic) -> None:  # fmt: skip
        self._log = logger
        self._burst = burst
        self._every = every_s
        self._now = now
        self._seen = 0
        self._suppressed = 0
        self._last = -float("inf")

    def warning(self, fmt: str, *args: object) -> None:
        self._emit(logging.WARNING, fmt, args)

    def info(self, fmt: str, *args: object) -> None:
        self._emit(logging.INFO, fmt, args)

    def _emit(self, level: int, fmt: str, args: tuple[object, ...]) -> None:
        self._seen += 1
        if self._seen <= self._burst:
            self._log.log(level, fmt, *args)
            if self._seen == self._burst:
                self._last = self._now()
            return
        t = self._now()
        if t - self._last >= self._every:
            self._log.log(level, fmt + " (and %d more suppressed since the last line)", *args,
                          self._suppressed)  # fmt: skip
            self._suppressed = 0
            self._last = t
        else:
            self._suppressed += 1
