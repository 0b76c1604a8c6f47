"""Helpers for tests that start real processes talking Zenoh on loopback (see conftest.py)."""

from __future__ import annotations

import math
import os
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from ardusub_sim.vehicle import SimMonitor
from interfaces.keys import Keys
from runtime.session import free_tcp_port


def _slack() -> float:
    raw = os.environ.get("DP_HIL_TEST_SLACK", "4")
    try:
        slack = float(raw)
    except ValueError:
        slack = math.nan
    if not (math.isfinite(slack) and slack > 0):
        msg = f"DP_HIL_TEST_SLACK: expected a factor > 0, got {raw!r}"
        raise ValueError(msg)
    return slack


SLACK = _slack()
"""The suite's one allowance for a loaded machine (``DP_HIL_TEST_SLACK``, default 4).

A timing check is ``measured <= promise + SLACK * headroom`` (``within``): the promise is what
the code under test guarantees (a watchdog's timeout, a lease, a flush interval) and stays
fixed; the headroom, the scheduling noise of a shared machine, is what scales. Every deadline a
test waits for an event (``deadline``, and the waits of Inbox, Alive, Service and the sim's
monitor) is scaled by it too. 4 holds on 2 cores with two busy processes and more beside the
suite (load average 6 to 11); 1 leaves an idle machine's headroom.
"""


def deadline(seconds: float) -> float:
    """How long a test waits for an event that should take about ``seconds``, scaled by SLACK."""
    return SLACK * seconds


def bound(promise: float, headroom: float) -> float:
    """The upper bound of a timing check: ``promise`` plus ``headroom`` scaled by SLACK."""
    return promise + SLACK * headroom


def within(what: str, measured: float, promise: float, headroom: float, unit: str = "ms") -> None:
    """Assert ``measured <= bound(promise, headroom)``, saying by how much it missed."""
    limit = bound(promise, headroom)
    assert measured <= limit, (
        f"{what}: {measured:.3g} {unit}, {measured - limit:.3g} {unit} over the bound "
        f"{limit:.3g} {unit} (promised {promise:g} + headroom {headroom:g} x slack {SLACK:g})"
    )


@dataclass(frozen=True)
class Net:
    """One test's private Zenoh network: the rendezvous port, a unique namespace, and the port
    the vehicle side (plant-service or mavlink-bridge) listens on for the controller."""

    port: int
    keys: Keys
    vehicle_port: int = field(default_factory=free_tcp_port)

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    @property
    def vehicle_endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.vehicle_port}"

    def service_args(self) -> list[str]:
        return ["--namespace", self.keys.namespace, "--connect", self.endpoint]

    def vehicle_args(self) -> list[str]:
        """A plant-service's or mavlink-bridge's flags, connected as ``hil run`` connects one."""
        return [*self.service_args(), "--listen", self.vehicle_endpoint]

    def controller_args(self) -> list[str]:
        """dp-service's flags: the rendezvous, and a configured link to the vehicle side, which
        Zenoh redials after a stall of either (a link that gossip found is not)."""
        return [*self.service_args(), "--connect", self.vehicle_endpoint]


class Service:
    """A service started as ``python -m MODULE ARGS``, its output captured to a log file."""

    def __init__(self, module: str, args: list[str], log_path: Path) -> None:
        self.module = module
        self.log_path = log_path
        self._log = log_path.open("w")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen([sys.executable, "-m", module, *args], stdout=self._log,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     env=env)  # fmt: skip

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def wait(self, timeout: float = 30.0) -> int:
        return self.proc.wait(deadline(timeout))

    def signal(self, sig: int) -> None:
        self.proc.send_signal(sig)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        self._log.close()


class Inbox:
    """Samples of one key, decoded by ``decode``, queued as (receive time ns, message)."""

    def __init__(self, decode: Callable[[bytes], Any]) -> None:
        self.q: queue.SimpleQueue[tuple[int, Any]] = queue.SimpleQueue()
        self.decode = decode
        self.count = 0

    def __call__(self, sample: Any) -> None:
        self.count += 1
        self.q.put((time.monotonic_ns(), self.decode(bytes(sample.payload))))

    def next(self, timeout: float = 20.0) -> tuple[int, Any]:
        """The next message; queue.Empty after ``deadline(timeout)`` s."""
        return self.q.get(timeout=deadline(timeout))

    def wait_for(self, pred: Callable[[Any], bool], timeout: float = 20.0) -> tuple[int, Any]:
        """The first message for which ``pred`` holds; raises TimeoutError after
        ``deadline(timeout)`` s."""
        timeout = deadline(timeout)
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0:
                msg = f"no matching message within {timeout} s"
                raise TimeoutError(msg)
            try:
                t, m = self.q.get(timeout=left)
            except queue.Empty:
                continue
            if pred(m):
                return t, m


class Alive:
    """Tracks the liveliness tokens of a namespace; ``wait(role)`` blocks until it is (not)
    there."""

    def __init__(self) -> None:
        self.roles: set[str] = set()
        self.cond = threading.Condition()

    def __call__(self, sample: Any) -> None:
        import zenoh

        role = str(sample.key_expr).rsplit("/", 1)[-1]
        with self.cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self.roles.add(role)
            else:
                self.roles.discard(role)
            self.cond.notify_all()

    def wait(self, role: str, present: bool = True, timeout: float = 30.0) -> None:
        timeout = deadline(timeout)
        with self.cond:
            ok = self.cond.wait_for(lambda: (role in self.roles) == present, timeout)
        if not ok:
            msg = f"liveliness of {role} did not become {present} within {timeout} s"
            raise TimeoutError(msg)


def start_sim_and_controller(spawn: Any, net: Any, alive: Any, monitor: Any, tmp_path: Path,
                             port: int, *sim_args: str) -> tuple[Any, Any]:  # fmt: skip
    """The sim (pitch90, summary in ``tmp_path/sim.json``, MAVLink out to ``port``) and
    dp-service at the sim's 50 Hz, returned once the controller is live: a bridge started after
    this has its first state answered (the controller's schedule starts at its first state)."""
    sim = spawn("ardusub_sim", "--connection", f"udpout:127.0.0.1:{port}", "--scenario",
                "pitch90", "--initial-mode", "0", "--monitor", monitor.address, "--summary",
                str(tmp_path / "sim.json"), *sim_args)  # fmt: skip
    dp = spawn("dp_service", *net.controller_args(), "--scenario", "pitch90", "--rate", "50")
    alive.wait("controller")
    return sim, dp


class SimVehicleMonitor(SimMonitor):
    """The simulated ArduSub's event monitor (``ardusub_sim.vehicle.SimMonitor``), its waits
    scaled by the suite's slack (``SLACK``)."""

    def wait(self, pred: Callable[[dict[str, Any]], bool], timeout: float = 20.0) -> dict[str, Any]:
        return super().wait(pred, deadline(timeout))


@pytest.fixture
def monitor() -> Iterator[SimMonitor]:
    """A monitor for the simulated vehicles a test starts (``--monitor monitor.address``); the
    conftest of each directory whose tests run the sim imports it."""
    m = SimVehicleMonitor()
    yield m
    m.close()
