"""LatencyHistogram: percentiles exact to its 1 us bins, in fixed memory."""

from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.histogram import LatencyHistogram


def test_percentiles_match_the_samples_to_one_microsecond() -> None:
    rng = np.random.default_rng(5)
    samples = (rng.lognormal(math.log(300e3), 0.6, 50_000)).astype(np.int64)  # ns, ~300 us
    h = LatencyHistogram()
    for ns in samples.tolist():
        h.add(ns)
    assert h.count == len(samples)
    ordered = np.sort(samples)
    for p in (1, 50, 90, 99, 99.9):
        rank = max(1, -(-len(samples) * p // 100))  # the p % sample (nearest-rank definition)
        exact = ordered[int(rank) - 1] / 1e3
        got = h.percentile_us(p)
        assert got is not None and exact - 1.0 < got <= exact, p
    assert h.percentile_us(100) == samples.max() / 1e3


def test_memory_stays_fixed_and_outliers_keep_the_exact_maximum() -> None:
    h = LatencyHistogram()
    size = len(h._bins)
    for ns in (5_000, 7_000, 9_000, 3_600_000_000_000, -2_000):  # an hour-long stall, a clock step
        h.add(ns)
    assert len(h._bins) == size == LatencyHistogram.MAX_US + 1
    assert h.percentile_us(100) == 3.6e9  # us
    assert h.percentile_us(20) == 0.0  # the negative one counts as 0
    assert h.percentile_us(50) == 7.0
    assert h.percentile_us(90) == LatencyHistogram.MAX_US  # the outlier's shared last bin


def test_empty_and_bad_percentiles() -> None:
    h = LatencyHistogram()
    assert h.percentile_us(50) is None
    with pytest.raises(ValueError, match="percentage"):
        h.percentile_us(101)
