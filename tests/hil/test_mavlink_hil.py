"""The HIL loop over MAVLink: dp-service <-Zenoh-> mavlink-bridge <-MAVLink UDP-> the ArduSub sim,
each a real process on loopback, and the bridge's failsafes as the vehicle sees them."""

from __future__ import annotations

import json
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from support import start_sim_and_controller, within

from ardusub_sim.vehicle import SimMonitor, free_udp_port
from bridge.service import status_key
from interfaces.messages import BridgeStatus, ThrusterCommand, VehicleState
from physics.quaternion import quat_angle, quat_from_euler

pytestmark = pytest.mark.integration

HOLD_S = 22.0
"""Realtime seconds of the pitch-90 hold; the errors are judged over its last 2 s."""
ATTITUDE_BOUND_DEG = 1.0
POSITION_BOUND_M = 0.02
"""Bounds after 20 s (the pure simulation settles to 0.5 deg and 1 cm in 2.3 s and 11.5 s)."""


def _start(spawn: Any, net: Any, alive: Any, monitor: SimMonitor, tmp_path: Path,
           *bridge_args: str, sim_args: tuple[str, ...] = ()) -> tuple[Any, Any, Any]:  # fmt: skip
    """sim and dp-service first, then the bridge once the controller is up."""
    port = free_udp_port()
    sim, dp = start_sim_and_controller(spawn, net, alive, monitor, tmp_path, port, *sim_args)
    bridge = spawn("bridge", *net.vehicle_args(), "--connection", f"udpin:127.0.0.1:{port}",
                   "--summary", str(tmp_path / "bridge.json"), *bridge_args)  # fmt: skip
    return sim, dp, bridge


def _stop(bridge: Any, sim: Any, tmp_path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """Once the bridge has been told to stop: its exit, the sim's, and their summaries (sim,
    bridge), with the bridge's latency printed."""
    assert bridge.wait(20) == 0, bridge.log()
    sim.signal(signal.SIGTERM)
    assert sim.wait(20) == 0
    fig = json.loads((tmp_path / "sim.json").read_text())
    b = json.loads((tmp_path / "bridge.json").read_text())
    print(
        f"  bridge: wrench receipt -> sent p50 {b['wrench_to_send_us_p50']:.0f} us, p99 "
        f"{b['wrench_to_send_us_p99']:.0f} us; sim: {fig['late_steps']} late physics steps"
    )
    return fig, b


def _neutral(after_ns: int = 0) -> Callable[[dict[str, Any]], bool]:
    """Matches motor outputs going neutral at or after ``after_ns`` (the sim's monotonic ns)."""
    return lambda e: e["event"] == "outputs" and e["neutral"] and e["t_ns"] >= after_ns


def _active(after_ns: int = 0) -> Callable[[dict[str, Any]], bool]:
    return lambda e: e["event"] == "outputs" and not e["neutral"] and e["t_ns"] >= after_ns


def _hold(states: Any, hold_s: float) -> tuple[Any, Any, Any, list[Any]]:
    """States until ``hold_s`` s after the first: (t s, attitude error deg, position error m)."""
    _, first = states.next(timeout=30)
    got = [first]
    while got[-1].stamp_ns - first.stamp_ns < hold_s * 1e9:
        got.append(states.next(timeout=10)[1])
    t = np.array([(s.stamp_ns - first.stamp_ns) / 1e9 for s in got])
    eta = np.array([s.eta for s in got])
    q_d = quat_from_euler(0.0, np.pi / 2, 0.0)
    att = np.array([np.degrees(quat_angle(e[3:], q_d)) for e in eta])
    pos = np.linalg.norm(eta[:, :3], axis=1)  # the setpoint is the NED origin
    return t, att, pos, got


def _report(label: str, t: Any, att: Any, pos: Any, after_s: float) -> None:
    late = t >= after_s
    at = {s: (att[k], 100 * pos[k]) for s in (2, 5, 10, 15) if (k := np.searchsorted(t, s))
          and k < t.size}  # fmt: skip
    print(f"{label}: " + ", ".join(f"t={s}s {a:.2f} deg {p:.1f} cm" for s, (a, p) in at.items()))
    print(f"  after {after_s:g} s: attitude error max {att[late].max():.3f} deg, position error "
          f"max {100 * pos[late].max():.2f} cm; {t.size / t[-1]:.1f} states/s")  # fmt: skip


def _assert_telemetry_rate(per_s: float) -> None:
    """The bridge republishes the sim's 50 Hz telemetry: a loaded machine costs the sim a few
    steps (it skips rather than bursts, its summary's late_steps), a lost or doubled stream
    costs far more."""
    within("states/s short of the 50 Hz telemetry", 50.0 - per_s, 0.0, 2.5, "/s")
    assert per_s <= 50.0 * 1.05, f"{per_s:.1f} states/s"


def test_dp_service_holds_pitch90_through_the_bridge_and_disarms_on_exit(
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
    sim, _dp, bridge = _start(spawn, net, alive, monitor, tmp_path, "--arm")
    assert monitor.wait(lambda e: e["event"] == "mode", timeout=30)["custom_mode"] == 19
    assert monitor.wait(lambda e: e["event"] == "armed")["reason"] == "command"
    t, att, pos, got = _hold(states, HOLD_S)
    late = t >= 20.0
    _report("pitch90 over MAVLink (pilot mode)", t, att, pos, 20.0)
    assert pos[0] == pytest.approx(1.0, abs=0.05) and att[0] == pytest.approx(90.0, abs=1.0)
    assert att[late].max() < ATTITUDE_BOUND_DEG
    assert pos[late].max() < POSITION_BOUND_M
    _assert_telemetry_rate(len(got) / t[-1])
    assert records.count >= 0.95 * len(got)
    rec = records.next()[1]
    assert not rec.dry_run and len(rec.force) == 8
    # SIGINT: neutral, then disarm (it armed), then exit 0
    t_int = time.monotonic_ns()  # before the signal: a fast reaction still counts
    bridge.signal(signal.SIGINT)
    neutral = monitor.wait(_neutral(t_int))
    disarmed = monitor.wait(lambda e: e["event"] == "disarmed")
    assert disarmed["reason"] == "command" and neutral["t_ns"] <= disarmed["t_ns"]
    print(f"  SIGINT -> neutral after {(neutral['t_ns'] - t_int) / 1e6:.1f} ms, disarmed after "
          f"{(disarmed['t_ns'] - t_int) / 1e6:.1f} ms")  # fmt: skip
    fig, b = _stop(bridge, sim, tmp_path)
    # No failsafe while the bridge flew it. The sim runs on after the bridge has disarmed and
    # exited, and ArduSub (ArduSub/failsafe.cpp, failsafe_pilot_input_check) counts a
    # pilot-input failsafe 3 s after the last input armed or not: a slow exit may add one then.
    assert not [e for e in monitor.events
                if e["event"] == "failsafe" and e["t_ns"] <= disarmed["t_ns"]]  # fmt: skip
    assert fig["armed"] is False
    assert fig["ignored_inputs"] == 0 and fig["mavlink1_frames"] == 0  # all MAVLink 2
    # ours, at 1 Hz (a bridge starved on a busy machine sends a few fewer)
    assert fig["gcs_heartbeats"] <= b["wall_time_s"] + 2.0, (fig["gcs_heartbeats"], b)
    within("GCS heartbeats short of 1 Hz", b["wall_time_s"] - fig["gcs_heartbeats"], 0.0, 2.0,
           "heartbeats")  # fmt: skip
    assert "RC_CHANNELS_OVERRIDE" not in fig["received"]  # 4.6: pitch and roll in s, t
    assert b["rejected_total"] == 0 and b["link_losses"] == 0


def test_thrusters_mode_on_passthrough_outputs_is_refused_before_anything_is_sent(
    spawn: Any,
    net: Any,
    alive: Any,
    monitor: SimMonitor,
    tmp_path: Path,
) -> None:
    # RCIN passthrough is not gated by arming and the pilot-input failsafe neutralises RC
    # channels 1..6 only: a dead bridge would leave thrusters 7 and 8 running
    params = [a for i in range(1, 9) for a in ("--param", f"SERVO{i}_FUNCTION={50 + i}")]
    sim, _dp, bridge = _start(spawn, net, alive, monitor, tmp_path, "--arm", "--output-mode",
                              "thrusters", sim_args=tuple(params))  # fmt: skip
    assert bridge.wait(30) == 1, bridge.log()
    log = bridge.log()
    assert "REFUSED: thruster 7 (RC channel 7)" in log and "thruster 8 (RC channel 8)" in log
    assert "leaves this thruster running" in log
    sim.signal(signal.SIGTERM)
    assert sim.wait(20) == 0
    fig = json.loads((tmp_path / "sim.json").read_text())
    assert fig["actuator_messages"] == 0 and fig["armed"] is False
    assert "400" not in fig["commands"]  # never asked to arm


def test_a_dead_or_hung_controller_means_neutral_at_the_vehicle(
    spawn: Any,
    net: Any,
    session: Any,
    alive: Any,
    inbox: Any,
    monitor: SimMonitor,
    tmp_path: Path,
) -> None:
    timeout_s = 0.25
    _sim, dp, bridge = _start(spawn, net, alive, monitor, tmp_path, "--arm", "--wrench-timeout",
                              str(timeout_s))  # fmt: skip
    monitor.wait(lambda e: e["event"] == "armed", timeout=30)
    first = monitor.wait(_active())
    monitor.wait(_active(first["t_ns"] + 1_000_000_000))  # a second of control
    # hung: the liveliness token stays (until the lease), the wrenches stop -> the wrench timeout
    t_stop = time.monotonic_ns()  # before the signal: a fast reaction still counts
    dp.signal(signal.SIGSTOP)
    hung = (monitor.wait(_neutral(t_stop))["t_ns"] - t_stop) / 1e9
    dp.signal(signal.SIGCONT)
    monitor.wait(_active(t_stop))
    # killed: the token goes at once
    t_kill = time.monotonic_ns()  # before the signal: a fast reaction still counts
    dp.signal(signal.SIGKILL)
    killed = (monitor.wait(_neutral(t_kill))["t_ns"] - t_kill) / 1e9
    print(f"controller hung (SIGSTOP): neutral at the vehicle after {1e3 * hung:.0f} ms (wrench "
          f"timeout {1e3 * timeout_s:.0f} ms); killed: after {1e3 * killed:.1f} ms")  # fmt: skip
    # the bridge's wrench timeout: not before it (the last wrench came <= 20 ms before the stop)
    assert hung >= timeout_s - 0.03, f"neutral {1e3 * hung:.0f} ms after the stop"
    within("neutral after SIGSTOP of the controller", hung, timeout_s, 0.06, "s")
    # killed: its token goes at once, sooner than the wrench timeout (which would be >= 0.22 s)
    within("neutral after kill -9 of the controller", killed, 0.0, 0.1, "s")
    assert killed < timeout_s - 0.03, f"neutral {1e3 * killed:.0f} ms after the kill"
    # neutral keeps streaming (no pilot-input failsafe): SIGINT, then it disarms
    bridge.signal(signal.SIGINT)
    assert monitor.wait(lambda e: e["event"] in ("disarmed", "failsafe"))["event"] == "disarmed"
    assert bridge.wait(20) == 0, bridge.log()
    assert "controller left" in bridge.log()


def test_dry_run_sends_nothing_and_a_dead_vehicle_is_reported(
    spawn: Any,
    net: Any,
    session: Any,
    alive: Any,
    inbox: Any,
    monitor: SimMonitor,
    tmp_path: Path,
) -> None:
    records = inbox(net.keys.thrusters, ThrusterCommand.from_bytes)
    statuses = inbox(status_key(net.keys), BridgeStatus.from_bytes)
    sim, _dp, bridge = _start(spawn, net, alive, monitor, tmp_path, "--dry-run", "--arm")
    n_real = 0
    for _ in range(100):  # two seconds of computed commands, each recorded as a dry run
        rec = records.next(timeout=30)[1]
        assert rec.dry_run
        n_real += bool(np.any(rec.force))
    assert n_real >= 90
    st = statuses.wait_for(lambda s: s.output == "active")[1]
    assert (st.dry_run, st.commands_sent, st.link) == (True, 0, "up")
    t_kill = time.monotonic_ns()  # before the signal: a fast reaction still counts
    sim.signal(signal.SIGTERM)
    assert sim.wait(20) == 0
    t_lost, lost = statuses.wait_for(lambda s: s.link == "lost", timeout=10)
    print(
        f"vehicle gone: the bridge reports the lost link {(t_lost - t_kill) / 1e9:.2f} s after "
        f"the kill, {lost.heartbeat_age:.3f} s after the last heartbeat (timeout 3 s)"
    )
    # the heartbeat timeout (3 s), by the bridge's clock and by ours (heartbeats come at 1 Hz)
    assert lost.heartbeat_age >= 3.0, lost
    within("heartbeat age when the link is reported lost", lost.heartbeat_age, 3.0, 0.1, "s")
    assert (t_lost - t_kill) / 1e9 >= 1.9, f"lost {(t_lost - t_kill) / 1e9:.3f} s after the kill"
    within("link lost after the kill", (t_lost - t_kill) / 1e9, 3.0, 0.3, "s")
    assert (lost.output, lost.reason) == ("stopped", "link_lost")
    # a second later (by the bridge's clock), still lost, and nothing recorded as sent since
    later = statuses.wait_for(lambda s: s.heartbeat_age > lost.heartbeat_age + 1.0)[1]
    assert (later.link, later.output, later.commands_sent) == ("lost", "stopped", 0)
    assert _drain_times(records, t_lost) == []
    fig = json.loads((tmp_path / "sim.json").read_text())
    assert fig["actuator_messages"] == 0 and fig["pilot_inputs"] == 0
    assert fig["commands"] == {"512": 1, "511": 3}  # version, message intervals: no mode, no arm
    assert fig["mode"] == 0 and fig["armed"] is False and fig["gcs_heartbeats"] >= 2
    bridge.signal(signal.SIGINT)
    assert bridge.wait(20) == 0, bridge.log()  # never armed: nothing to disarm
    assert "MAVLink heartbeat lost" in bridge.log()


def _drain_times(box: Any, after_ns: int) -> list[int]:
    """Receive times of everything queued in ``box`` later than ``after_ns``."""
    out = []
    while not box.q.empty():
        t, _ = box.q.get()
        if t > after_ns:
            out.append(t)
    return out


def test_config_errors_name_the_file_and_field(spawn: Any, tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[output]\nrate_hz = 0.0\n")
    p = spawn("bridge", "--config", str(bad))
    assert p.wait(30) == 2
    assert f"mavlink-bridge: {bad}: [output] rate_hz: expected a number in [1, 400], got 0.0" \
        in p.log()  # fmt: skip
    p = spawn("bridge", "--rate", "0")
    assert p.wait(30) == 2
    assert "mavlink-bridge: --rate (overriding " in p.log() and "got 0.0" in p.log()
