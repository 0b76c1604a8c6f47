"""mavlink-bridge against the simulated ArduSub of each firmware generation, over real MAVLink UDP,
with mixed motor directions: random feasible wrenches are realised by the simulated thrusters
(ardusub_sim's own model of the firmware) within 5 % of the force asked, and a bridge killed
with SIGKILL leaves every thruster neutral within the vehicle's failsafe time."""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from support import within

from ardusub_sim.vehicle import SimMonitor, free_udp_port, motor_sense, thruster_wrench
from bridge.service import status_key
from interfaces.keys import Role
from interfaces.messages import BridgeStatus, ThrusterCommand, VehicleState, Wrench
from physics.t200 import t200_curve
from physics.vehicle import load_vehicle

pytestmark = pytest.mark.integration

DIRECTIONS = (1.0, -1.0, 1.0, 1.0, 1.0, 1.0, -1.0, 1.0)
FS_TIMEOUT_S = 1.0
"""FS_PILOT_TIMEOUT of the simulated vehicles (ArduSub's default is 3 s; 1 s keeps runs short)."""
WRENCHES = 4


class Controller:
    """The test as the controller: its liveliness token, and the target wrench re-published at
    50 Hz stamped with the newest state (as dp-service answers states)."""

    def __init__(self, session: Any, net: Any, states: Any) -> None:
        self._session, self._keys, self._states = session, net.keys, states
        self.tau = np.zeros(6)
        self._stop = threading.Event()
        self._token = session.liveliness().declare_token(net.keys.alive(Role.CONTROLLER))
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        stamp = 0
        while not self._stop.wait(0.02):  # the publisher's pace, not a wait for an event
            while not self._states.q.empty():
                stamp = self._states.q.get()[1].stamp_ns
            if stamp:
                self._session.put(
                    self._keys.wrench, Wrench(stamp_ns=stamp, tau=self.tau).to_bytes()
                )

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self._token.undeclare()


def _settled_outputs(monitor: SimMonitor) -> dict[str, Any]:
    """The sim's next outputs once they stop changing (no new outputs event for 0.1 s: the
    previous call consumed every event of the previous wrench)."""
    last = monitor.wait(lambda e: e["event"] == "outputs")
    while True:
        try:
            last = monitor.wait(lambda e: e["event"] == "outputs", timeout=0.1)
        except TimeoutError:
            return last


# 4.6 (the sim's default) in the default run; 4.0 and 4.1 take ~15 s each on 2 cores: make soak.
# tests/bridge/test_vehicle_setup.py runs every generation through the same firmware model in
# process.
@pytest.mark.parametrize(("generation", "transport"), [
    pytest.param("4.0", "manual_control", marks=pytest.mark.soak),
    pytest.param("4.1", "rc_override", marks=pytest.mark.soak),
    ("4.6", "manual_control"),
])  # fmt: skip
def test_wrenches_are_realised_and_a_killed_bridge_leaves_every_thruster_neutral(
    generation: str,
    transport: str,
    spawn: Any,
    net: Any,
    session: Any,
    inbox: Any,
    monitor: SimMonitor,
    tmp_path: Path,
) -> None:
    port = free_udp_port()
    directions = [a for i, d in enumerate(DIRECTIONS, 1) if d < 0
                  for a in ("--param", f"MOT_{i}_DIRECTION=-1")]  # fmt: skip
    sim = spawn("ardusub_sim", "--connection", f"udpout:127.0.0.1:{port}", "--generation",
                generation, "--initial-mode", "0", "--fs-pilot-timeout", str(FS_TIMEOUT_S),
                "--monitor", monitor.address, *directions)  # fmt: skip
    config = tmp_path / "bridge.toml"
    config.write_text(f'[output.pilot]\ntransport = "{transport}"\n')
    states = inbox(net.keys.state, VehicleState.from_bytes)
    records = inbox(net.keys.thrusters, ThrusterCommand.from_bytes)
    ctl = Controller(session, net, states)
    bridge = spawn("bridge", *net.service_args(), "--config", str(config), "--connection",
                   f"udpin:127.0.0.1:{port}", "--arm")  # fmt: skip
    try:
        monitor.wait(lambda e: e["event"] == "armed", timeout=30)
        B = load_vehicle("bluerov2_heavy").B_config
        sense, curve = motor_sense(B), t200_curve(16.0)
        rng = np.random.default_rng(int(generation.replace(".", "")))
        for _ in range(WRENCHES):
            tau = np.concatenate([rng.uniform(-25, 25, 3), rng.uniform(-1.5, 1.5, 3)])
            ctl.tau = tau
            records.wait_for(lambda r, tau=tau: np.allclose(r.tau_requested, tau))
            out = _settled_outputs(monitor)
            got = thruster_wrench(out["pwm"], curve, sense, DIRECTIONS, B)
            err = np.linalg.norm(got[:3] - tau[:3]) / np.linalg.norm(tau[:3])
            print(
                f"{generation} {transport}: asked {np.round(tau, 2).tolist()}, the thrusters "
                f"gave {np.round(got, 2).tolist()}: force error {100 * err:.2f} %"
            )
            assert err <= 0.05, (tau, got, out)
        t_kill = time.monotonic_ns()  # before the signal: a fast reaction still counts
        bridge.signal(signal.SIGKILL)
        fs = monitor.wait(lambda e: e["event"] == "failsafe", timeout=10)
        neutral = monitor.wait(lambda e: e["event"] == "outputs")
        assert neutral["pwm"] == [1500] * 8 and neutral["t_ns"] == fs["t_ns"]
        delay = (neutral["t_ns"] - t_kill) / 1e9
        print(f"  bridge killed: every thruster at 1500 us after {delay:.3f} s "
              f"(FS_PILOT_TIMEOUT {FS_TIMEOUT_S:g} s)")  # fmt: skip
        within("thrusters neutral after kill -9 of the bridge", delay, FS_TIMEOUT_S, 0.1, "s")
    finally:
        ctl.close()
        sim.signal(signal.SIGTERM)
        assert sim.wait(20) == 0, sim.log()


def test_no_position_from_the_vehicle_is_said_once_and_keeps_the_outputs_neutral(
    spawn: Any,
    net: Any,
    session: Any,
    inbox: Any,
    monitor: SimMonitor,
    tmp_path: Path,
) -> None:
    port = free_udp_port()
    sim = spawn("ardusub_sim", "--connection", f"udpout:127.0.0.1:{port}", "--no-position",
                "--monitor", monitor.address)  # fmt: skip
    statuses = inbox(status_key(net.keys), BridgeStatus.from_bytes)
    states = inbox(net.keys.state, VehicleState.from_bytes)
    ctl = Controller(session, net, states)
    ctl.tau = np.array([20.0, 0, 0, 0, 0, 0])
    bridge = spawn("bridge", *net.service_args(), "--connection", f"udpin:127.0.0.1:{port}",
                   "--arm")  # fmt: skip
    try:
        monitor.wait(lambda e: e["event"] == "armed", timeout=30)
        st = statuses.wait_for(lambda s: s.reason == "no_position")[1]
        assert (st.output, st.link) == ("neutral", "up")
        later = statuses.wait_for(lambda s: s.stamp_ns > st.stamp_ns + 1_500_000_000)[1]
        assert later.reason == "no_position" and later.states_published == 0
        assert states.count == 0
        assert not [e for e in monitor.drain() if e["event"] == "outputs" and not e["neutral"]]
        bridge.signal(signal.SIGINT)
        assert bridge.wait(20) == 0, bridge.log()
        assert bridge.log().count("no position from the vehicle") == 1
    finally:
        ctl.close()
        sim.signal(signal.SIGTERM)
        assert sim.wait(20) == 0, sim.log()
