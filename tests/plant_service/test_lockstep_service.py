"""plant-service's lockstep callback: the compiled step and the general one do the same things.

``PlantService`` on a stand-in session (it records what is published): the same wrenches fed to
one service that takes the compiled step and to one whose compiled step always declines give
the same published states, applied wrenches, counters, latencies and end of run.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from interfaces.keys import Keys
from interfaces.messages import pack_wrench, unpack_state
from physics.scenario import Mode
from physics.vehicle import load_vehicle
from plant_service import kernel
from plant_service.service import PlantConfig, PlantService
from runtime.clock import Clock


@dataclass
class _Pub:
    key: str
    sent: list[bytes] = field(default_factory=list)

    def put(self, payload: bytes, **_: Any) -> None:
        self.sent.append(payload)


class _Session:
    """What PlantService declares on a Zenoh session, recording the publications."""

    def __init__(self) -> None:
        self.pubs: dict[str, _Pub] = {}

    def declare_publisher(self, key: str, **_: Any) -> _Pub:
        return self.pubs.setdefault(key, _Pub(key))

    def declare_subscriber(self, *_: Any, **__: Any) -> object:
        return object()

    def liveliness(self) -> _Session:
        return self

    def zid(self) -> str:
        return "5eed"

    def declare_token(self, *_: Any) -> object:
        return object()


class _Clock(Clock):
    def __init__(self) -> None:
        self.t = 1_000_000

    def now_ns(self) -> int:
        self.t += 7_000
        return self.t

    def sleep_until(self, t_ns: int, stop: Any) -> bool:  # pragma: no cover - lockstep never sleeps
        raise AssertionError


@dataclass
class _Payload:
    data: bytes

    def to_bytes(self) -> bytes:
        return self.data


@dataclass
class _Sample:
    payload: _Payload
    source_info: None = None  # no source id: the one source, followed


def _service(compiled: bool, monkeypatch: pytest.MonkeyPatch) -> tuple[PlantService, _Session]:
    veh = load_vehicle("bluerov2_heavy")
    cfg = PlantConfig(vehicle=veh, mode=Mode.LOCKSTEP, rate_hz=1000.0, plant_step=1e-3,
                      current=np.array([0.1, 0.0, 0.0]), eta0=np.array([0, 0, 1.0, 1, 0, 0, 0]),
                      nu0=np.zeros(6), steps=120, keys=Keys("test/plant"))  # fmt: skip
    session = _Session()
    monkeypatch.setattr("plant_service.service.source_info", lambda pub: None)
    svc = PlantService(cfg, session, clock=_Clock())
    if not compiled:  # every wrench then takes the general path
        monkeypatch.setattr(svc, "_lockstep_period", lambda data, rx: False)
    return svc, session


def test_the_compiled_lockstep_step_does_what_the_general_one_does(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    real = kernel.lockstep_period
    taken = [0]

    def counted(*args: Any) -> Any:
        r, payload = real(*args)
        taken[0] += payload.size > 0
        return r, payload

    monkeypatch.setattr(kernel, "lockstep_period", counted)
    runs, counts = [], []
    for compiled in (True, False):
        svc, session = _service(compiled, monkeypatch)
        taken[0] = 0  # not the kernels' own warm-up calls
        with svc._lock:
            svc._publish(0)
        rng = np.random.default_rng(4)
        k = 0
        for i in range(160):  # past the 120 steps: the last wrenches find the run done
            tau = (rng.normal(size=6) * (300.0 if i % 7 == 0 else 20.0)).tolist()  # some clipped
            stamp = k * 1_000_000 if i % 11 else max(0, (k - 1) * 1_000_000)  # some stale
            svc._on_wrench(_Sample(_Payload(pack_wrench(stamp, tau))))
            k = svc._k
        state_key, applied_key = svc.cfg.keys.state, svc.cfg.keys.applied_wrench
        counts.append(taken[0])
        runs.append((session.pubs[state_key].sent, session.pubs[applied_key].sent,
                     svc.stats.as_dict(svc.rejects), svc._done.is_set(),
                     svc.state.tolist()))  # fmt: skip
    fast, general = runs
    assert fast == general
    states, applied, stats, done, _ = fast
    assert done and stats["steps"] == 121 and len(states) == 121
    assert [unpack_state(s)[0] for s in states] == [k * 1_000_000 for k in range(121)]
    assert 5 < len(applied) < 120 and stats["stale_wrenches"] > 5 and stats["wrenches"] == 121
    # in the first run all 120 steps were the compiled one (the 121st wrench answers the last
    # state, after the run ended: counted, not stepped)
    assert counts == [120, 0]
    assert stats["latency_us_p50"] == pytest.approx(7.0)
