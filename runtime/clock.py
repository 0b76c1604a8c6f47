"""Clocks: services read time only through a Clock, so tests can drive it."""

from __future__ import annotations

import os
import threading
import time
from typing import Protocol

__all__ = ["Clock", "ManualClock", "MonotonicClock"]

_REALTIME = frozenset({os.SCHED_FIFO, os.SCHED_RR})


class Clock(Protocol):
    """Integer-nanosecond monotonic time and a sleep that an event can interrupt."""

    def now_ns(self) -> int:
        """Monotonic time, ns."""
        ...

    def sleep_until(self, t_ns: int, stop: threading.Event) -> bool:
        """Block until ``now_ns() >= t_ns`` or ``stop`` is set; True if stopped."""
        ...


class MonotonicClock:
    """The system's monotonic clock (shared by every process on one machine)."""

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until(self, t_ns: int, stop: threading.Event) -> bool:
        # Event.wait wakes some 50-100 us late under the normal scheduler (timer slack, the
        # wake-up), so the last ~0.2 ms is a spin. A thread in a real-time class has no timer
        # slack and wakes within some 30 us: it sleeps until 50 us before and spins only those,
        # for a spin there holds a CPU at real-time priority, ahead of the loop's other threads.
        realtime = os.sched_getscheduler(0) in _REALTIME
        while True:
            remaining = t_ns - time.monotonic_ns()
            if stop.is_set():
                return True
            if remaining <= 0:
                return False
            if remaining > 300_000:
                stop.wait((remaining - 200_000) / 1e9)
            elif realtime and remaining > 80_000:
                time.sleep((remaining - 50_000) / 1e9)
            elif remaining > 50_000:
                time.sleep(0)


class ManualClock:
    """A clock that moves only when told to, or when someone sleeps on it (tests)."""

    def __init__(self, start_ns: int = 0) -> None:
        self._t = start_ns

    def now_ns(self) -> int:
        return self._t

    def advance(self, dt_ns: int) -> None:
        self._t += dt_ns

    def sleep_until(self, t_ns: int, stop: threading.Event) -> bool:
        self._t = max(self._t, t_ns)
        return stop.is_set()
