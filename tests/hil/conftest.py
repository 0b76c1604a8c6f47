"""Shared by the tests that run the simulated ArduSub: its event monitor."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest
from support import deadline

from ardusub_sim.vehicle import SimMonitor


class Monitor(SimMonitor):
    """The sim's event monitor, its waits scaled by the suite's slack (support.SLACK)."""

    def wait(self, pred: Callable[[dict[str, Any]], bool], timeout: float = 20.0) -> dict[str, Any]:
        return super().wait(pred, deadline(timeout))


@pytest.fixture
def monitor() -> Iterator[SimMonitor]:
    m = Monitor()
    yield m
    m.close()
