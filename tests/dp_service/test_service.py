"""dp-service as a real OS process on loopback Zenoh: one wrench per state, rejection, reset."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time
from typing import Any

import numpy as np
import pytest
from support import deadline

from dp_service.service import INPUT_QUEUE
from interfaces.messages import (
    BridgeStatus,
    ControllerInput,
    ControllerStatus,
    Setpoint,
    VehicleState,
    Wrench,
)

pytestmark = pytest.mark.integration

PERIOD_NS = 10_000_000


def _state(k: int, p: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> bytes:
    return VehicleState(
        stamp_ns=k * PERIOD_NS, eta=[*p, 1.0, 0.0, 0.0, 0.0], nu=[0.0] * 6
    ).to_bytes()


def test_one_wrench_per_state_with_its_stamp_and_bad_input_is_counted(
    spawn: Any, net: Any, session: Any, alive: Any, inbox: Any
) -> None:
    wrenches = inbox(net.keys.wrench, Wrench.from_bytes)
    status = inbox(net.keys.controller_status, ControllerStatus.from_bytes)
    svc = spawn("dp_service", *net.service_args(), "--status-rate", "0")
    alive.wait("controller")
    pub = session.declare_publisher(net.keys.state)
    for k in range(5):
        pub.put(_state(k, (0.5, 0.0, 0.0)))
        _, w = wrenches.next()
        assert w.stamp_ns == k * PERIOD_NS
        assert np.isfinite(w.tau).all()
    # it holds the first pose it saw: at that pose and at rest the position part of tau is ~0
    _, st = status.wait_for(lambda m: m.steps == 5)
    np.testing.assert_allclose(st.z1, 0.0, atol=1e-12)
    assert st.has_setpoint
    # hostile payloads are rejected, counted by reason, and the loop goes on
    pub.put(b"\x00\x01\x00\x00garbage")
    pub.put(_state(5)[:-9])
    pub.put(_state(3))  # stamp going backwards
    pub.put(_state(6))
    _, w = wrenches.wait_for(lambda m: m.stamp_ns == 6 * PERIOD_NS)
    _, st = status.wait_for(lambda m: m.steps == 6)
    assert st.rejected_total == 3
    counts = dict(zip(st.reject_reasons, st.reject_counts, strict=True))
    assert counts["stamp_not_increasing"] == 1
    assert sum(counts.values()) == 3
    svc.signal(signal.SIGTERM)
    assert svc.wait() == 0
    assert "stopping after 6 steps, 3 rejected inputs" in svc.log()


def test_reset_query_zeroes_the_estimates(spawn: Any, net: Any, session: Any, alive: Any,
                                          inbox: Any) -> None:  # fmt: skip
    status = inbox(net.keys.controller_status, ControllerStatus.from_bytes)
    spawn("dp_service", *net.service_args(), "--status-rate", "0")
    alive.wait("controller")
    pub = session.declare_publisher(net.keys.state)
    # a moving vehicle makes the adaptation integrate
    moving = [0.3, 0.2, 0.1, 0.2, 0.1, 0.3]
    for k in range(20):
        pub.put(
            VehicleState(stamp_ns=k * PERIOD_NS, eta=[0, 0, 0, 1, 0, 0, 0], nu=moving).to_bytes()
        )
    _, before = status.wait_for(lambda m: m.steps == 20)
    assert np.abs(before.theta_hat).max() > 1e-3
    replies = list(session.get(net.keys.reset, timeout=10.0))
    assert [bytes(r.ok.payload) for r in replies if r.ok is not None] == [b"reset"]
    pub.put(VehicleState(stamp_ns=20 * PERIOD_NS, eta=[0, 0, 0, 1, 0, 0, 0], nu=moving).to_bytes())
    _, after = status.wait_for(lambda m: m.steps == 21)
    # one step of adaptation since the reset: dt * Gamma * |Y^T z2| is far below the 20-step value
    assert np.abs(after.theta_hat).max() < 0.1 * np.abs(before.theta_hat).max()


def test_hil_setpoint_is_applied_at_the_next_state_and_acknowledged(
    spawn: Any, net: Any, session: Any, alive: Any, inbox: Any
) -> None:
    status = inbox(net.keys.controller_status, ControllerStatus.from_bytes)
    inputs = inbox(net.keys.controller_input, ControllerInput.from_bytes)
    spawn("dp_service", *net.service_args(), "--status-rate", "0")
    alive.wait("controller")
    cli = subprocess.Popen(
        [sys.executable, "-m", "hil", "setpoint", "1", "-2", "3", "0", "0", "90",
         "--namespace", net.keys.namespace, "--connect", net.endpoint, "--wait", "60"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    pub = session.declare_publisher(net.keys.state)
    # states until the command has its acknowledgement: the setpoint applies at one of them
    z1_by_step: dict[int, Any] = {}
    k = 0
    end = time.monotonic() + deadline(60)  # the command starts slowly on a loaded machine
    while cli.poll() is None and time.monotonic() < end:
        pub.put(_state(k))
        _, st = status.wait_for(lambda m, n=k + 1: m.steps == n)
        z1_by_step[st.steps] = st.z1
        k += 1
    out, err = cli.communicate(timeout=60)
    assert cli.returncode == 0, err
    found = re.search(r"setpoint applied by the controller after step (\d+)", out)
    assert found is not None, out
    n = int(found[1])
    _, rec = inputs.next()
    assert (rec.kind, rec.steps, rec.after_state) == (ControllerInput.SETPOINT, n, n > 0)
    assert Setpoint.from_bytes(rec.payload).eta_d[:3].tolist() == [1.0, -2.0, 3.0]
    # before it, the first pose is held; from step n + 1 on: z1 = [p - p_d; 2 eps_e] with
    # p_d = (1, -2, 3) and a yaw error of -90 deg -> 2 eps_e = (0, 0, -sqrt 2)
    if n > 0:
        np.testing.assert_allclose(z1_by_step[n], 0.0, atol=1e-12)
    if n + 1 not in z1_by_step:
        pub.put(_state(k))
        _, st = status.wait_for(lambda m: m.steps == n + 1)
        z1_by_step[n + 1] = st.z1
    np.testing.assert_allclose(z1_by_step[n + 1][:3], [-1.0, 2.0, -3.0], atol=1e-12)
    np.testing.assert_allclose(z1_by_step[n + 1][3:], [0.0, 0.0, -np.sqrt(2.0)], atol=1e-9)


def test_the_estimates_reset_when_the_bridge_drives_the_vehicle_again(
    spawn: Any, net: Any, session: Any, alive: Any, inbox: Any
) -> None:
    status = inbox(net.keys.controller_status, ControllerStatus.from_bytes)
    svc = spawn("dp_service", *net.service_args(), "--status-rate", "0")
    alive.wait("controller")
    states = session.declare_publisher(net.keys.state)
    bridge = session.declare_publisher(net.keys.bridge_status)
    moving = [0.3, 0.2, 0.1, 0.2, 0.1, 0.3]
    k = 0

    def step() -> ControllerStatus:
        nonlocal k
        states.put(VehicleState(stamp_ns=k * PERIOD_NS, eta=[0, 0, 0, 1, 0, 0, 0],
                                nu=moving).to_bytes())  # fmt: skip
        k += 1
        return status.wait_for(lambda m: m.steps == k)[1]  # type: ignore[no-any-return]

    def until(ok: Any) -> ControllerStatus:
        # a bridge status and the next state travel on different keys: Zenoh does not promise
        # their order, so step until the controller shows that it took the status
        for _ in range(50):
            st = step()
            if ok(st):
                return st
        raise AssertionError(f"not seen within 50 steps; last status {st}")

    def bridge_says(t_s: float, *, armed: bool) -> None:
        bridge.put(BridgeStatus(stamp_ns=round(t_s * 1e9), link="up", output="active",
                                armed=armed).to_bytes())  # fmt: skip

    bridge_says(0.0, armed=True)
    wound = np.abs(until(lambda st: k >= 20).tau_d_hat).max()
    assert wound > 1e-3
    bridge_says(1.0, armed=False)  # disarmed: nothing acts on the vehicle; the estimates go on
    for _ in range(10):
        wound = max(wound, np.abs(step().tau_d_hat).max())
    bridge_says(3.0, armed=True)  # 2 s later, by the bridge's stamps
    until(lambda st: np.abs(st.tau_d_hat).max() < 0.1 * wound)  # reset, then a few steps
    bridge.put(b"\x00\x01\x00\x00not a status")
    until(lambda st: st.rejected_total == 1)
    svc.signal(signal.SIGTERM)
    assert svc.wait() == 0
    log = svc.log()
    assert "the bridge no longer drives the vehicle: disarmed; the estimates are reset" in log
    resumed = "adaptive estimates reset: the bridge drives the vehicle again after 2.0 s"
    assert log.count(resumed) == 1
    assert "rejected bridge status" in log


def test_setpoints_between_two_states_the_newest_one_applies_bad_ones_are_counted(
    spawn: Any, net: Any, session: Any, alive: Any, inbox: Any
) -> None:
    status = inbox(net.keys.controller_status, ControllerStatus.from_bytes)
    inputs = inbox(net.keys.controller_input, ControllerInput.from_bytes)
    spawn("dp_service", *net.service_args(), "--status-rate", "0")
    alive.wait("controller")
    states = session.declare_publisher(net.keys.state)
    setpoints = session.declare_publisher(net.keys.setpoint)
    resets = session.declare_publisher(net.keys.reset)
    states.put(_state(0))
    status.wait_for(lambda m: m.steps == 1)
    flood = [Setpoint(stamp_ns=i, eta_d=[0.01 * i, 0, 1, 1, 0, 0, 0]).to_bytes() for i in range(50)]
    for data in flood:
        setpoints.put(data)
    setpoints.put(b"\x00\x01\x00\x00not a setpoint")  # the newest, but invalid
    for _ in range(3):
        resets.put(b"")
    # samples of other keys may come before or after the next state: step until the last
    # setpoint has been applied; each state applies what came since the one before
    records: list[ControllerInput] = []

    def resets_applied() -> int:
        return sum(1 + r.superseded for r in records if r.kind == ControllerInput.RESET)

    k = 1
    while not any(r.payload == flood[-1] for r in records) or resets_applied() < 3:
        assert k < 500, records
        states.put(_state(k))
        _, st = status.wait_for(lambda m, n=k + 1: m.steps == n)
        while inputs.count > len(records):
            records.append(inputs.next()[1])
        k += 1
    states.put(_state(k))
    _, st = status.wait_for(lambda m: m.steps == k + 1)
    np.testing.assert_allclose(st.z1[:3], [0.0 - 0.49, 0.0, -1.0], atol=1e-12)
    while st.rejected_total == 0:  # the bad one came after the last good one, on the same key
        assert k < 500
        k += 1
        states.put(_state(k))
        _, st = status.wait_for(lambda m, n=k + 1: m.steps == n)
    assert dict(zip(st.reject_reasons, st.reject_counts, strict=True)) == {"truncated": 1}
    sp_records = [r for r in records if r.kind == ControllerInput.SETPOINT]
    # Zenoh keeps the newest INPUT_QUEUE samples of a key between two states: the older ones of
    # a burst are dropped before the service sees them, so at most the burst is accounted for
    assert len(flood) >= sum(1 + r.superseded for r in sp_records) >= 1
    assert all(r.superseded < INPUT_QUEUE for r in sp_records)
    assert sp_records[-1].payload == flood[-1] and not sp_records[-1].refused
    assert all(r.steps == r.stamp_ns // PERIOD_NS + 1 for r in records)
    assert resets_applied() == 3


def test_forged_jumps_just_under_the_limit_never_move_the_schedule(
    spawn: Any, net: Any, session: Any, alive: Any, inbox: Any
) -> None:
    import zenoh

    status = inbox(net.keys.controller_status, ControllerStatus.from_bytes)
    svc = spawn("dp_service", *net.service_args(), "--scenario", "schedule")
    alive.wait("controller")
    # this session's states carry no source id and it has no plant token: the controller follows
    # it (no other source), but it is not live, so no new timeline of it is ever followed
    block = zenoh.CongestionControl.BLOCK
    pub = session.declare_publisher(net.keys.state, congestion_control=block)
    for k in range(200):  # 2 s of a 100 Hz plant
        pub.put(_state(k))
    for i in range(6):  # 9.9 s ahead (max_stamp_jump_s = 10), six consistent states
        pub.put(_state(199 + 990 + i))
    for k in range(200, 400):
        pub.put(_state(k))
    _, st = status.wait_for(lambda m: m.steps == 400)
    counts = dict(zip(st.reject_reasons, st.reject_counts, strict=True))
    assert counts == {"stamp_jump": 6}
    # the schedule's first step (2 m north) holds; its 12 s step (1 m down) has not fired at 4 s
    np.testing.assert_allclose(st.z1[:3], [-2.0, 0.0, 0.0], atol=1e-12)
    svc.signal(signal.SIGTERM)
    assert svc.wait() == 0
