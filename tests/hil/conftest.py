"""Shared by the tests that run the simulated ArduSub: its event monitor (``support.monitor``)."""

from __future__ import annotations

from support import monitor  # noqa: F401 (the fixture, found by its name)
