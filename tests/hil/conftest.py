"""Shared by the tests that run the simulated ArduSub: its event monitor."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from hil.ardusub_sim import SimMonitor


@pytest.fixture
def monitor() -> Iterator[SimMonitor]:
    m = SimMonitor()
    yield m
    m.close()
