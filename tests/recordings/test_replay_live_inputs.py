"""A realtime run steered live (setpoints, resets, a bridge arming, disarming) replays bit for bit.

The inputs reach dp-service and the recorder on different links, so the recorder's receive order
says little about the step at which dp-service applied each one; ``hil replay`` applies them
where dp-service says it did (``{ns}/controller/input``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import random
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from hil.run import RunOptions, RunResult, run_scenario
from interfaces.keys import Keys, Role
from interfaces.messages import BridgeStatus, ControllerInput, Setpoint
from physics.quaternion import quat_from_euler
from physics.scenario import Mode, load_scenario
from recordings import metadata as meta
from recordings.replay import AS_APPLIED, replay
from recordings.replay import format_result as format_replay
from runtime.session import SessionSettings, free_tcp_port, zenoh_config

pytestmark = pytest.mark.integration

BUSY = "import time\nend = time.monotonic() + 120\nwhile time.monotonic() < end:\n    pass\n"


@contextlib.contextmanager
def _busy(n: int) -> Iterator[None]:
    """``n`` processes spinning on a CPU each (they stop by themselves after 2 minutes)."""
    procs = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(n)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()


STEER_S = 4.0
"""How long the inputs go on from when the controller is up: well inside the 7 s run, so that
dp-service answers a state after the last of them."""


def _steer(keys: Keys, port: int, stop: threading.Event, seed: int) -> dict[str, int]:
    """Join the run and send setpoints, resets (puts and queries) and bridge statuses at random
    moments for STEER_S; returns how many of each were sent."""
    import zenoh

    rng = random.Random(seed)
    sent = {"setpoint": 0, "reset": 0, "bridge": 0}
    settings = SessionSettings(connect=(f"tcp/127.0.0.1:{port}",))
    with zenoh.open(zenoh_config(settings)) as s:
        deadline = time.monotonic() + 60
        while not any(r.ok is not None for r in s.liveliness().get(keys.alive(Role.CONTROLLER),
                                                                    timeout=0.5)):  # fmt: skip
            assert time.monotonic() < deadline, "the run's controller never came up"
        pubs = {k: s.declare_publisher(k) for k in (keys.setpoint, keys.reset, keys.bridge_status)}
        armed, bridge_ns = True, time.monotonic_ns()
        end = time.monotonic() + STEER_S
        while not stop.wait(rng.uniform(0.0, 0.2)) and time.monotonic() < end:
            what = rng.random()
            if what < 0.5:
                q = quat_from_euler(0.0, 0.0, rng.uniform(-3.0, 3.0))
                eta_d = [rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(0.5, 1.0),
                         *q.tolist()]  # fmt: skip
                pubs[keys.setpoint].put(Setpoint(stamp_ns=time.time_ns(), eta_d=eta_d).to_bytes())
                sent["setpoint"] += 1
            elif what < 0.7:
                if rng.random() < 0.5:
                    pubs[keys.reset].put(b"")
                else:
                    list(s.get(keys.reset, timeout=5.0))
                sent["reset"] += 1
            else:
                # gaps of 0.4-1.6 s by the bridge's stamps: some re-arms reset the estimates
                bridge_ns += rng.randint(400_000_000, 1_600_000_000)
                armed = not armed
                status = BridgeStatus(stamp_ns=bridge_ns, link="up", output="active", armed=armed)
                pubs[keys.bridge_status].put(status.to_bytes())
                sent["bridge"] += 1
    return sent


def _steered_run(tmp_path: Path, seed: int) -> tuple[RunResult, dict[str, int]]:
    sc = dataclasses.replace(load_scenario("current"), mode=Mode.REALTIME, duration=7.0)
    keys = Keys(f"test/t{uuid.uuid4().hex[:10]}")
    port = free_tcp_port()
    stop = threading.Event()
    sent: dict[str, int] = {}

    def steer() -> None:
        sent.update(_steer(keys, port, stop, seed))

    t = threading.Thread(target=steer, daemon=True)
    t.start()
    try:
        res = run_scenario(sc, RunOptions(port=port, namespace=keys.namespace,
                                          log_dir=tmp_path / "logs",
                                          recording=tmp_path / "run.mcap"))  # fmt: skip
    finally:
        stop.set()
        t.join(60)
    assert not t.is_alive()
    return res, sent


# The busy variant is a soak test: the suite's loaded check (the whole suite from a clean clone
# beside two busy processes) runs the idle variant under the same load.
@pytest.mark.parametrize("busy", [pytest.param(0, id="idle"),
                                  pytest.param(2, id="two-busy-processes",
                                               marks=pytest.mark.soak)])  # fmt: skip
def test_a_realtime_run_steered_live_replays_bit_for_bit(tmp_path: Path, read_mcap: Any,
                                                         busy: int) -> None:  # fmt: skip
    with _busy(busy):
        res, sent = _steered_run(tmp_path, seed=1234 + busy)
    assert res.recording is not None and res.recorder_error is None
    assert sent["setpoint"] >= 10 and sent["reset"] >= 4 and sent["bridge"] >= 4, sent

    d = read_mcap(res.recording)
    inputs = [m for _, _, m in d.on(f"/{_namespace(d)}/controller/input")]
    kinds = [m.kind for m in inputs]
    assert [m.sequence for m in inputs] == list(range(len(inputs)))
    # every bridge status is applied on its own; setpoints and resets that came within one period
    # are merged into the newest
    assert kinds.count(ControllerInput.BRIDGE_STATUS) == sent["bridge"]
    setpoints = [m for m in inputs if m.kind == ControllerInput.SETPOINT]
    assert sum(1 + m.superseded for m in setpoints) == sent["setpoint"]
    resets = [m for m in inputs if m.kind == ControllerInput.RESET]
    assert sum(1 + m.superseded for m in resets) == sent["reset"]

    r = replay(res.recording)
    assert r.inputs == AS_APPLIED
    assert (r.inputs_late, r.inputs_unapplied, r.inputs_lost) == (0, 0, 0)
    assert r.setpoints == len(setpoints)
    assert r.resets >= len(resets)
    assert r.ok, format_replay(r)
    assert r.max_relative.max() == 0.0, format_replay(r)  # bit for bit


def _namespace(d: Any) -> str:
    return str(d.metadata[meta.RUN]["namespace"])
