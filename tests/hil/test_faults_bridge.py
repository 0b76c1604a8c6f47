"""Faults of mavlink-bridge in realtime: kill -9 and SIGSTOP while dp-service and the simulated
ArduSub run (dp-service <-Zenoh-> mavlink-bridge <-MAVLink UDP-> ardusub_sim/, pitch90).

The others notice: dp-service through the bridge's liveliness token (lease 1 s), the vehicle
through its pilot-input failsafe (3 s without MANUAL_CONTROL / RC override: neutral controls,
then disarm; until then the last override stays applied, as on ArduSub). A new bridge process
with the same arguments rejoins without restarting dp-service or the vehicle and control
resumes; a stopped one that is continued resumes without a burst of stale commands. Each test
prints the figures it measured.
"""

from __future__ import annotations

import datetime as dt
import re
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from support import deadline, start_sim_and_controller, within

from ardusub_sim.vehicle import SimMonitor, free_udp_port
from bridge.service import status_key
from interfaces.messages import BridgeStatus, ThrusterCommand, VehicleState
from physics.quaternion import quat_angle, quat_from_euler

pytestmark = pytest.mark.integration

LEASE_S = 1.0
"""The Zenoh transport lease of every process (runtime.session.DEFAULT_LEASE_MS)."""
FS_PILOT_TIMEOUT_S = 3.0
"""The sim's FS_PILOT_TIMEOUT and RC_OVERRIDE_TIME (ArduSub's defaults)."""
RATE_HZ = 50.0
"""The bridge's command stream (and dp-service's state rate)."""
Q_D = quat_from_euler(0.0, np.pi / 2, 0.0)


def _att_err(s: VehicleState) -> float:
    """Attitude error to the pitch90 setpoint, deg."""
    return float(np.degrees(quat_angle(s.eta[3:], Q_D)))


class Rig:
    """sim, dp-service and a bridge (``--arm``), started as test_mavlink_hil does."""

    def __init__(self, spawn: Any, net: Any, alive: Any, monitor: SimMonitor,
                 tmp_path: Path) -> None:  # fmt: skip
        self.spawn, self.net, self.alive, self.monitor = spawn, net, alive, monitor
        self.port = free_udp_port()
        self.sim, self.dp = start_sim_and_controller(spawn, net, alive, monitor, tmp_path,
                                                     self.port, "--monitor-inputs")  # fmt: skip
        self.bridge = self.start_bridge()

    def start_bridge(self) -> Any:
        return self.spawn("bridge", *self.net.vehicle_args(), "--connection",
                          f"udpin:127.0.0.1:{self.port}", "--arm")  # fmt: skip


def _log_line_time(service: Any, pattern: str, after: float, timeout: float = 10.0) -> float:
    """Wall-clock time (s) of the first line of ``service``'s log matching ``pattern`` and
    stamped after ``after`` (time.time()), waiting for it to be written."""
    rx = re.compile(r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) .*" + pattern, re.M)
    timeout = deadline(timeout)
    end = time.monotonic() + timeout
    while True:
        for m in rx.finditer(service.log()):
            t = dt.datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()
            if t >= after - 0.001:  # asctime has ms resolution
                return t
        if time.monotonic() > end:
            msg = f"no log line matching {pattern!r} after {after} within {timeout} s"
            raise TimeoutError(msg)
        time.sleep(0.02)  # polling the log file for the line (an event, not a fixed wait)


def _event(kind: str, after_ns: int, **fields: Any) -> Callable[[dict[str, Any]], bool]:
    return lambda e: (
        e["event"] == kind
        and e["t_ns"] >= after_ns
        and all(e.get(k) == v for k, v in fields.items())
    )


def _settle(states: Any, below_deg: float = 1.0, timeout: float = 30.0) -> int:
    """Receive time (ns) of the first state whose attitude error is below ``below_deg``."""
    return int(states.wait_for(lambda s: _att_err(s) < below_deg, timeout=timeout)[0])


def _queued(box: Any, after_ns: int = 0) -> list[tuple[int, Any]]:
    """Everything queued in ``box`` now, received after ``after_ns``."""
    out = []
    while not box.q.empty():
        t, m = box.q.get()
        if t > after_ns:
            out.append((t, m))
    return out


def _clock_offset(states: Any, n: int = 25) -> int:
    """The sim's clock against ours from the next ``n`` states: receive ns - stamp ns, its
    smallest (least delayed) value."""
    return min(t - s.stamp_ns for t, s in (states.next() for _ in range(n)))


def _no_burst_no_stale(monitor: SimMonitor, states: Any, records: Any, t_c: int, offset: int,
                       window_s: float = 1.0) -> dict[str, float]:  # fmt: skip
    """After SIGCONT at ``t_c``: what the vehicle and dp-service got over ``window_s``.

    Returns the figures; asserts that no state nor command that went out after SIGCONT is for a
    moment before it (what queued while the bridge was stopped is dropped) and that the vehicle
    got at most the stream's rate (no burst of queued commands). A busy machine may still delay
    a fresh one (its age at receipt, in the figures).
    """
    end = t_c + int(window_s * 1e9)
    inputs = []
    while True:  # the inputs the vehicle took in the window (the monitor's events, in order)
        e = monitor.wait(lambda e: e["event"] == "input" and e["t_ns"] >= t_c, timeout=5)
        if e["t_ns"] > end:
            break
        inputs.append(e)
    mc = np.array([e["t_ns"] for e in inputs if e["message"] == "MANUAL_CONTROL"])
    per_200ms = max((int(((mc >= t) & (mc < t + 200_000_000)).sum()) for t in mc), default=0)
    st = [(t, m) for t, m in _queued(states, t_c) if t <= end]
    rec = [(t, m) for t, m in _queued(records, t_c) if t <= end and np.any(m.force)]
    state_age = max(((t - m.stamp_ns - offset) / 1e9 for t, m in st), default=0.0)
    att = [_att_err(m) for _, m in st]
    cmd_age = max(((t - m.stamp_ns - offset) / 1e9 for t, m in rec), default=0.0)
    # how long before SIGCONT the oldest one was stamped (stamp + offset: when it could have
    # arrived at the earliest); one queued during the stop would be up to the stop's length
    state_before = max(((t_c - m.stamp_ns - offset) / 1e9 for _, m in st), default=0.0)
    cmd_before = max(((t_c - m.stamp_ns - offset) / 1e9 for _, m in rec), default=0.0)
    fig = {
        "window_s": window_s,
        "first_input_s": (inputs[0]["t_ns"] - t_c) / 1e9 if inputs else -1.0,
        "inputs": len(mc),
        "max_per_200ms": per_200ms,
        "states": len(st),
        "max_state_age_s": state_age,
        "commands": len(rec),
        "max_command_age_s": cmd_age,
        "state_before_s": state_before,
        "command_before_s": cmd_before,
        "first_att_err_deg": att[0] if att else float("nan"),
        "under_1deg_s": next(
            ((t - t_c) / 1e9 for (t, _), a in zip(st, att, strict=True) if a < 1.0), float("nan")
        ),
        "max_att_err_deg": max(att, default=float("nan")),
    }
    # the stream's rate, and re-sends next to a wrench or a busy machine's delay bunching a few
    # (the queue of a 1 s stop would be 50 at once)
    within("most MANUAL_CONTROL in 200 ms after SIGCONT", per_200ms, 0.2 * RATE_HZ, 4, "msgs")
    within("oldest state published after SIGCONT, stamped before it", state_before, 0.0, 0.1, "s")
    within("oldest command after SIGCONT, stamped before it", cmd_before, 0.0, 0.1, "s")
    return fig


def test_bridge_killed_the_vehicle_fails_safe_and_a_new_bridge_rejoins(
    spawn: Any,
    net: Any,
    session: Any,
    alive: Any,
    inbox: Any,
    monitor: SimMonitor,
    tmp_path: Path,
) -> None:
    states = inbox(net.keys.state, VehicleState.from_bytes)
    rig = Rig(spawn, net, alive, monitor, tmp_path)
    monitor.wait(lambda e: e["event"] == "armed", timeout=30)
    alive.wait("bridge")
    _settle(states)
    t0, w0 = time.monotonic_ns(), time.time()  # before the signal: a fast reaction still counts
    rig.bridge.signal(signal.SIGKILL)
    alive.wait("bridge", present=False, timeout=10)
    gone_s = (time.monotonic_ns() - t0) / 1e9
    dp_s = _log_line_time(rig.dp, r"peer left: \S*/alive/bridge", w0) - w0
    # the vehicle: the last override stays until RC_OVERRIDE_TIME, and FS_PILOT_TIMEOUT after
    # the last input the failsafe: neutral controls, then disarm
    fs = monitor.wait(_event("failsafe", t0), timeout=10)
    disarmed = monitor.wait(_event("disarmed", t0, reason="failsafe"))
    neutral = next(e for e in monitor.events if _event("outputs", t0, neutral=True)(e))
    last_input = max(e["t_ns"] for e in monitor.events
                     if e["event"] == "input" and e["t_ns"] < fs["t_ns"])  # fmt: skip
    fs_s, neutral_s, disarm_s = ((e["t_ns"] - t0) / 1e9 for e in (fs, neutral, disarmed))
    quiet_s = (fs["t_ns"] - last_input) / 1e9
    print(f"bridge kill -9: its token gone for the test after {1e3 * gone_s:.0f} ms, dp-service "
          f"logs the peer left after {1e3 * dp_s:.0f} ms; the vehicle keeps the last command, then "
          f"neutral outputs {neutral_s:.3f} s, failsafe {fs_s:.3f} s, disarmed {disarm_s:.3f} s "
          f"after the kill ({quiet_s:.3f} s after the last input)")  # fmt: skip
    # a closed transport: at once
    within("bridge token gone after kill -9", gone_s, 0.0, 0.2, "s")
    within("dp-service logs the bridge left", dp_s, 0.0, 0.2, "s")
    _assert_failsafe_timing(quiet_s)
    assert neutral_s <= fs_s <= disarm_s
    within("disarmed after the kill", disarm_s, FS_PILOT_TIMEOUT_S, 0.05, "s")
    # neutral from then on (a command in flight at the kill may still land just after it)
    assert not any(_event("outputs", neutral["t_ns"], neutral=False)(e) for e in monitor.events)
    # a new process, same arguments: rejoins, re-arms, and control brings the vehicle back
    t_r = time.monotonic_ns()
    rig.bridge = rig.start_bridge()
    armed = monitor.wait(_event("armed", t_r, reason="command"), timeout=30)
    alive.wait("bridge", timeout=30)
    back_s = (time.monotonic_ns() - t_r) / 1e9
    dp_back_s = _log_line_time(rig.dp, r"peer joined: \S*/alive/bridge", w0 + 1.0) - w0
    active = monitor.wait(_event("outputs", t_r, neutral=False), timeout=20)
    t_first, first = _first_after(states, t_r)
    drift = _att_err(first)
    t_ok = _settle(states, timeout=30)
    print(f"  new bridge: armed {(armed['t_ns'] - t_r) / 1e9:.2f} s, token {back_s:.2f} s, "
          f"thrust {(active['t_ns'] - t_r) / 1e9:.2f} s after its start (dp-service logs it "
          f"joined {dp_back_s - (t_r - t0) / 1e9:.2f} s after); attitude error {drift:.1f} deg "
          f"at its first state, under 1 deg {(t_ok - t_first) / 1e9:.2f} s later")  # fmt: skip
    assert drift > 1.0  # the vehicle drifted while unpowered...
    assert (t_ok - t_first) / 1e9 < 10.0  # ...and is under control again
    assert rig.dp.proc.poll() is None and rig.sim.proc.poll() is None  # neither restarted


def _first_after(box: Any, t_ns: int, timeout: float = 20.0) -> tuple[int, Any]:
    """The first message of ``box`` received after ``t_ns`` (older ones are dropped)."""
    deadline = time.monotonic() + timeout
    while True:
        t, m = box.next(timeout=max(0.0, deadline - time.monotonic()))
        if t > t_ns:
            return t, m


def test_bridge_stopped_then_continued_resumes_without_a_burst(
    spawn: Any,
    net: Any,
    session: Any,
    alive: Any,
    inbox: Any,
    monitor: SimMonitor,
    tmp_path: Path,
) -> None:
    states = inbox(net.keys.state, VehicleState.from_bytes)
    records = inbox(net.keys.thrusters, ThrusterCommand.from_bytes)
    statuses = inbox(status_key(net.keys), BridgeStatus.from_bytes)
    rig = Rig(spawn, net, alive, monitor, tmp_path)
    monitor.wait(lambda e: e["event"] == "armed", timeout=30)
    alive.wait("bridge")
    _settle(states)
    offset = _clock_offset(states)
    # 1. hung for longer than the lease, shorter than the vehicle's failsafe
    t0, w0 = time.monotonic_ns(), time.time()
    rig.bridge.signal(signal.SIGSTOP)
    alive.wait("bridge", present=False, timeout=10)
    gone_s = (time.monotonic_ns() - t0) / 1e9
    dp_s = _log_line_time(rig.dp, r"peer left: \S*/alive/bridge", w0) - w0
    t_c = time.monotonic_ns()
    rig.bridge.signal(signal.SIGCONT)
    short = _no_burst_no_stale(monitor, states, records, t_c, offset, window_s=2.0)
    stopped_s = (t_c - t0) / 1e9
    assert not any(e["event"] in ("failsafe", "disarmed") for e in monitor.events)
    alive.wait("bridge", timeout=10)
    print(f"bridge SIGSTOP: its token gone for the test after {1e3 * gone_s:.0f} ms, dp-service "
          f"logs the peer left after {1e3 * dp_s:.0f} ms (lease {1e3 * LEASE_S:.0f} ms); the "
          f"vehicle keeps the last command; SIGCONT after {stopped_s:.2f} s: {_fmt(short)}; "
          f"attitude error {short['first_att_err_deg']:.2f} deg at the first state (open loop "
          f"while hung), at most {short['max_att_err_deg']:.2f} deg, under 1 deg again "
          f"{short['under_1deg_s']:.2f} s after SIGCONT")  # fmt: skip
    within("bridge token gone after SIGSTOP", gone_s, LEASE_S, 0.5 * LEASE_S, "s")
    within("dp-service logs the stopped bridge left", dp_s, LEASE_S, 0.5 * LEASE_S, "s")
    n_min = 0.8 * 2.0 * RATE_HZ
    assert short["inputs"] >= n_min and short["commands"] >= n_min  # resumed
    assert short["max_att_err_deg"] < 20.0 and short["under_1deg_s"] < 2.0  # and in control
    # 2. hung past the vehicle's failsafe: neutral and disarmed at 3 s; continued, the bridge
    # drops what queued meanwhile and resumes the stream, the vehicle stays disarmed
    _settle(states)
    offset = _clock_offset(states)
    t0 = time.monotonic_ns()
    rig.bridge.signal(signal.SIGSTOP)
    fs = monitor.wait(_event("failsafe", t0), timeout=10)
    disarmed = monitor.wait(_event("disarmed", t0, reason="failsafe"))
    neutral = next(e for e in monitor.events if _event("outputs", t0, neutral=True)(e))
    last_input = max(e["t_ns"] for e in monitor.events
                     if e["event"] == "input" and e["t_ns"] < fs["t_ns"])  # fmt: skip
    quiet_s = (fs["t_ns"] - last_input) / 1e9
    t_c = time.monotonic_ns()
    rig.bridge.signal(signal.SIGCONT)
    long = _no_burst_no_stale(monitor, states, records, t_c, offset, window_s=2.0)
    print(
        f"  SIGSTOP past the failsafe: neutral outputs {(neutral['t_ns'] - t0) / 1e9:.3f} s, "
        f"disarmed {(disarmed['t_ns'] - t0) / 1e9:.3f} s after the stop ({quiet_s:.3f} s after "
        f"the last input); SIGCONT after {(t_c - t0) / 1e9:.2f} s: {_fmt(long)}"
    )
    _assert_failsafe_timing(quiet_s)
    assert "stalled for" in rig.bridge.log()
    # the bridge says what it found: the link up again, the vehicle disarmed (by its failsafe)
    st = statuses.wait_for(lambda s: s.stamp_ns > t_c and s.link == "up" and not s.armed)[1]
    assert st.output in ("active", "neutral") and st.custom_mode == 19
    assert long["inputs"] >= 0.4 * 2.0 * RATE_HZ  # the stream is back (after a fresh heartbeat)
    assert rig.dp.proc.poll() is None and rig.sim.proc.poll() is None


def _assert_failsafe_timing(quiet_s: float) -> None:
    """The vehicle's failsafe comes FS_PILOT_TIMEOUT after its last input: never before it (to
    20 ms: the two events' stamps), and late only by the sim's scheduling."""
    assert quiet_s >= FS_PILOT_TIMEOUT_S - 0.02, f"failsafe {quiet_s:.3f} s after the last input"
    within("failsafe after the last input", quiet_s, FS_PILOT_TIMEOUT_S, 0.05, "s")


def _fmt(fig: dict[str, float]) -> str:
    return (
        f"first input to the vehicle {1e3 * fig['first_input_s']:.0f} ms after, "
        f"{fig['inputs']:.0f} MANUAL_CONTROL in {fig['window_s']:g} s (at most "
        f"{fig['max_per_200ms']:.0f} in 200 ms), the oldest state published "
        f"{1e3 * fig['max_state_age_s']:.0f} ms and command "
        f"{1e3 * fig['max_command_age_s']:.0f} ms old, stamped at most "
        f"{1e3 * fig['state_before_s']:.0f} / {1e3 * fig['command_before_s']:.0f} ms before "
        "SIGCONT"
    )
