"""Several vehicles on one Zenoh network: three controller + plant pairs under their own key
namespaces (``test/<run>/rov1`` ... ``rov3``), all clients of one ``hil.router`` on loopback.

No vehicle sees another's wrenches: each plant answers only its own controller (no stale
wrenches, no rejections, one wrench per state), and a wildcard observer on ``test/<run>/*/wrench``
sees under each namespace exactly the stamps of that namespace's own states (realtime stamps
are each plant's clock, so the three streams' stamps never coincide and a stray wrench would show).
"""

from __future__ import annotations

import json
import math
import threading
import uuid
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from netns_support import Procs, procs

from interfaces.messages import VehicleState, Wrench
from runtime.session import SessionSettings, free_tcp_port, zenoh_config

pytestmark = pytest.mark.integration

STEPS = 300  # 3 s at 100 Hz each, the three loops at once
VEHICLES = {"rov1": "pitch90", "rov2": "current", "rov3": "schedule"}


class WildcardObserver:
    """Stamps of every state and wrench under ``prefix/*``, per vehicle namespace."""

    def __init__(self, session: Any, prefix: str) -> None:
        self.states: dict[str, list[int]] = defaultdict(list)
        self.wrenches: dict[str, list[int]] = defaultdict(list)
        self.cond = threading.Condition()
        n = prefix.count("/") + 1
        self._subs = [
            session.declare_subscriber(f"{prefix}/*/state", self._on(self.states, VehicleState, n)),
            session.declare_subscriber(f"{prefix}/*/wrench", self._on(self.wrenches, Wrench, n)),
        ]

    def _on(self, into: dict[str, list[int]], cls: Any, n: int) -> Any:
        def callback(sample: Any) -> None:
            vehicle = str(sample.key_expr).split("/")[n]
            stamp = cls.from_bytes(bytes(sample.payload)).stamp_ns
            with self.cond:
                into[vehicle].append(stamp)
                self.cond.notify_all()

        return callback

    def wait(self, pred: Any, timeout: float) -> bool:
        with self.cond:
            return bool(self.cond.wait_for(pred, timeout))

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


@pytest.fixture
def ps(tmp_path: Path) -> Iterator[Procs]:
    with procs(tmp_path) as p:
        yield p


def test_three_vehicles_do_not_see_each_others_wrenches(ps: Procs, tmp_path: Path) -> None:
    import zenoh

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    prefix = f"test/t{uuid.uuid4().hex[:10]}"
    router = ps.module("router", "hil.router", "--listen", endpoint)
    router.wait_line("router up")
    client: Any = zenoh_config(SessionSettings(mode="client", listen=(), connect=(endpoint,)))
    with zenoh.open(client) as session:
        seen = WildcardObserver(session, prefix)
        plants = {}
        for rov, scenario in VEHICLES.items():
            args = ["-n", f"{prefix}/{rov}", "--zenoh-mode", "client", "--connect", endpoint]
            ps.module(f"{rov}-controller", "dp_service", "--scenario", scenario, *args)
            plants[rov] = ps.module(f"{rov}-plant", "plant_service", "--scenario", scenario,
                                    "--mode", "realtime", "--rate", "100", "--steps", str(STEPS),
                                    "--summary", str(tmp_path / f"{rov}.json"), *args)  # fmt: skip
        for rov, plant in plants.items():
            assert plant.proc.wait(60) == 0, f"{rov} plant:\n{plant.output()}"
        summaries = {rov: json.loads((tmp_path / f"{rov}.json").read_text()) for rov in VEHICLES}
        # the controllers are still up: their answers to the plants' last states are on the way
        complete = seen.wait(lambda: all(len(seen.wrenches[r]) >= summaries[r]["steps"]
                                         for r in VEHICLES), timeout=10)  # fmt: skip
        seen.close()
    router_log = router.output()
    assert router.stop() == 0
    for rov in VEHICLES:
        s = summaries[rov]
        print(f"\n[multi] {rov} ({VEHICLES[rov]}): plant {s['steps']} states, {s['wrenches']} "
              f"wrenches, stale {s['stale_wrenches']}, rejected {s['rejected_total']}, latency "
              f"p50/p99 {s['latency_us_p50']:.0f}/{s['latency_us_p99']:.0f} us, "
              f"{s['rate_hz']:.1f} Hz; observer under {rov}: {len(seen.states[rov])} states, "
              f"{len(seen.wrenches[rov])} wrenches")  # fmt: skip
    assert complete, "the observer did not see one wrench per state within 10 s"
    assert "session joined: client" in router_log
    for rov in VEHICLES:
        s, own = summaries[rov], set(seen.states[rov])
        others = set().union(*(seen.states[r] for r in VEHICLES if r != rov))
        assert s["steps"] == STEPS + 1
        assert s["stale_wrenches"] == 0
        assert s["rejected_total"] == 0
        # every state but the last few, whose answers were still on their way when the plant
        # stopped: under load answers lag by up to their worst latency, in 10 ms periods
        in_flight = 2 + math.ceil(s["latency_us_max"] / 10_000)
        assert s["steps"] - in_flight <= s["wrenches"] <= s["steps"], (s["wrenches"], in_flight)
        assert len(seen.states[rov]) == s["steps"]
        assert len(seen.wrenches[rov]) == s["steps"]  # one per state: no one else's
        assert set(seen.wrenches[rov]) == own  # each answers one of this vehicle's states...
        assert not own & others  # ...and the stamps tell the vehicles apart
