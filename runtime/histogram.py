"""Latency percentiles in fixed memory, for services that run for hours.

A list of every latency grows without bound (100 Hz for a day is 8.6 million samples); this
keeps a count per microsecond up to ``LatencyHistogram.MAX_US`` and the exact maximum, so p50 and
p99 are exact to 1 us in a fixed 0.8 MB whatever the run's length.
"""

from __future__ import annotations

__all__ = ["LatencyHistogram"]


class LatencyHistogram:
    """Counts of latencies in 1 us bins, 0 .. MAX_US (longer ones share the last bin)."""

    MAX_US = 100_000
    """Largest latency with its own bin, us (100 ms); beyond it only the maximum is exact."""

    __slots__ = ("_bins", "count", "max_ns")

    def __init__(self) -> None:
        self._bins = [0] * (self.MAX_US + 1)
        self.count = 0
        self.max_ns = 0

    def add(self, latency_ns: int) -> None:
        """Count one latency, ns (negative ones, from clock steps, count as 0)."""
        us = latency_ns // 1000
        self._bins[us if 0 <= us < self.MAX_US else (0 if us < 0 else self.MAX_US)] += 1
        self.count += 1
        if latency_ns > self.max_ns:
            self.max_ns = latency_ns

    def percentile_us(self, p: float) -> float | None:
        """The smallest latency (us, bin resolution) with at least p % of the samples at or
        below it; p = 100 gives the exact maximum. None when nothing was counted."""
        if not 0.0 <= p <= 100.0:
            msg = f"p: expected a percentage in [0, 100], got {p}"
            raise ValueError(msg)
        if self.count == 0:
            return None
        if p == 100.0:
            return self.max_ns / 1e3
        rank = max(1, -(-self.count * p // 100))  # ceil(count * p / 100), at least one sample
        seen = 0
        for us, n in enumerate(self._bins):
            seen += n
            if seen >= rank:
                return min(float(us), self.max_ns / 1e3)
        return self.max_ns / 1e3
