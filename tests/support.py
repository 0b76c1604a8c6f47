"""Helpers for tests that start real processes talking Zenoh on loopback (see conftest.py)."""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from interfaces.keys import Keys


@dataclass(frozen=True)
class Net:
    """One test's private Zenoh network: the rendezvous port and a unique namespace."""

    port: int
    keys: Keys

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def service_args(self) -> list[str]:
        return ["--namespace", self.keys.namespace, "--connect", self.endpoint]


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
        return self.proc.wait(timeout)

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
        return self.q.get(timeout=timeout)

    def wait_for(self, pred: Callable[[Any], bool], timeout: float = 20.0) -> tuple[int, Any]:
        """The first message for which ``pred`` holds; raises TimeoutError after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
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
    sim = spawn("hil.ardusub_sim", "--connection", f"udpout:127.0.0.1:{port}", "--scenario",
                "pitch90", "--initial-mode", "0", "--monitor", monitor.address, "--summary",
                str(tmp_path / "sim.json"), *sim_args)  # fmt: skip
    dp = spawn("dp_service", *net.service_args(), "--scenario", "pitch90", "--rate", "50")
    alive.wait("controller")
    return sim, dp
