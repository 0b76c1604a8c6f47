"""The simulated ArduSub's event monitor (the suite's rig, ``support.monitor``)."""

from __future__ import annotations

from support import monitor  # noqa: F401 (the fixture, found by its name)
