"""plant-service as a real OS process: realtime rate, and zero thrust when the controller dies."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from support import SLACK, within

from interfaces.messages import VehicleState, Wrench

pytestmark = pytest.mark.integration


def test_realtime_holds_its_rate_and_answers_arrive_in_time(
    spawn: Any, net: Any, session: Any, alive: Any, inbox: Any, tmp_path: Path
) -> None:
    states = inbox(net.keys.state, VehicleState.from_bytes)
    summary = tmp_path / "plant.json"
    spawn("dp_service", *net.service_args())
    alive.wait("controller")
    plant = spawn("plant_service", *net.service_args(), "--mode", "realtime", "--rate", "100",
                  "--steps", "300", "--summary", str(summary))  # fmt: skip
    assert plant.wait(60) == 0, plant.log()
    stamps = []
    while not states.q.empty():
        stamps.append(states.q.get()[1].stamp_ns)
    assert len(stamps) == 301
    periods = np.diff(stamps) / 1e6
    fig = json.loads(summary.read_text())
    print(f"realtime 100 Hz: period median {np.median(periods):.3f} ms, p99 "
          f"{np.percentile(periods, 99):.3f} ms; late {fig['late_periods']} of 300; "
          f"latency p50 {fig['latency_us_p50']:.0f} us "
          f"p99 {fig['latency_us_p99']:.0f} us")  # fmt: skip
    # the schedule is absolute (start + k T): the mean period is exact whatever the jitter
    assert (stamps[-1] - stamps[0]) / 300 / 1e6 == pytest.approx(10.0, rel=0.02)
    assert np.median(periods) == pytest.approx(10.0, abs=SLACK * 0.5)
    assert fig["steps"] == 301 and fig["wrenches"] >= 290
    assert fig["late_periods"] <= min(15 * SLACK, 150), fig  # an answer after the next state
    assert fig["zero_thrust_periods"] <= 2  # the very first period has no wrench yet


def test_killed_controller_means_zero_thrust_within_the_timeout(
    spawn: Any, net: Any, session: Any, alive: Any, inbox: Any
) -> None:
    applied = inbox(net.keys.applied_wrench, Wrench.from_bytes)
    ctrl = spawn("dp_service", *net.service_args())
    alive.wait("controller")
    # a 1 m depth offset from the held pose keeps the thrusters busy: hold at z = 0 from z = 1
    from interfaces.messages import Setpoint

    timeout_s = 0.1
    spawn("plant_service", *net.service_args(), "--mode", "realtime", "--rate", "100",
          "--wrench-timeout", str(timeout_s))  # fmt: skip
    alive.wait("plant")
    session.put(net.keys.setpoint, Setpoint(stamp_ns=0, eta_d=[0, 0, 1.0, 1, 0, 0, 0]).to_bytes())
    applied.wait_for(lambda w: abs(w.tau[2]) > 5.0)
    ctrl.signal(signal.SIGKILL)
    t_kill = time.monotonic_ns()
    _t_zero, w = applied.wait_for(lambda w: not np.any(w.tau))
    # the stamp is the plant's monotonic time at the start of the zero-thrust period
    delay_ms = (w.stamp_ns - t_kill) / 1e6
    print(f"controller killed: zero thrust applied from {delay_ms:.1f} ms after the kill "
          f"(timeout {timeout_s * 1e3:.0f} ms, period 10 ms)")  # fmt: skip
    # the last wrench came up to a period before the kill; zero from the next period's start
    within("zero thrust after the kill", delay_ms, timeout_s * 1e3 + 2 * 10.0, 5.0)
    # and it stays zero
    for _ in range(10):
        _, w = applied.next()
        assert not np.any(w.tau)
