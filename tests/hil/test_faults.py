"""Faults in realtime mode: kill -9 and SIGSTOP of the controller and the plant.

The others notice through liveliness (lease 1 s) and the wrench watchdog (0.1 s), the vehicle
side goes to zero thrust, and a restarted or resumed process rejoins without restarting the rest.
Each test prints the figures it measured.
"""

from __future__ import annotations

import re
import signal
import time
from typing import Any

import numpy as np
import pytest
from support import SLACK, within

from interfaces.messages import Setpoint, VehicleState, Wrench
from plant_service.service import _MAX_BEHIND

pytestmark = pytest.mark.integration

WRENCH_TIMEOUT = 0.1
LEASE_S = 1.0


def _busy(w: Wrench) -> bool:
    return abs(float(w.tau[2])) > 5.0


def _start_loop(spawn: Any, net: Any, session: Any, alive: Any, inbox: Any) -> tuple[Any, Any, Any]:
    applied = inbox(net.keys.applied_wrench, Wrench.from_bytes)
    ctrl = spawn("dp_service", *net.controller_args())
    plant = spawn("plant_service", *net.vehicle_args(), "--mode", "realtime", "--rate", "100",
                  "--wrench-timeout", str(WRENCH_TIMEOUT), "-v")  # fmt: skip
    alive.wait("controller")
    alive.wait("plant")
    # 1 m deeper than the start: the heave thrusters stay busy while the controller is healthy
    session.put(net.keys.setpoint, Setpoint(stamp_ns=0, eta_d=[0, 0, 1.0, 1, 0, 0, 0]).to_bytes())
    applied.wait_for(_busy)
    return ctrl, plant, applied


def _longest_run(flags: Any) -> int:
    """The most consecutive true ``flags``."""
    longest = run = 0
    for f in flags:
        run = run + 1 if f else 0
        longest = max(longest, run)
    return longest


def _within_lease(how: str, gone_ms: float) -> None:
    """A killed process's transport closes at once; a stopped one's link goes with the lease."""
    if how == "kill":
        within("token gone after kill -9", gone_ms, 0.0, 200.0)
    else:
        within("token gone after SIGSTOP", gone_ms, LEASE_S * 1e3, LEASE_S * 1e3)


@pytest.mark.parametrize("how", ["kill", "stop"])
def test_controller_fault_zero_thrust_then_rejoins(how: str, spawn: Any, net: Any, session: Any,
                                                   alive: Any, inbox: Any) -> None:  # fmt: skip
    ctrl, plant, applied = _start_loop(spawn, net, session, alive, inbox)
    t0 = time.monotonic_ns()
    ctrl.signal(signal.SIGKILL if how == "kill" else signal.SIGSTOP)
    _, w = applied.wait_for(lambda w: not np.any(w.tau))
    zero_ms = (w.stamp_ns - t0) / 1e6
    alive.wait("controller", present=False, timeout=10)
    gone_ms = (time.monotonic_ns() - t0) / 1e6
    if how == "kill":
        ctrl = spawn("dp_service", *net.controller_args())  # a new controller, same namespace
    else:
        ctrl.signal(signal.SIGCONT)
    alive.wait("controller", timeout=20)
    # the fresh controller holds the pose it first sees; the resumed one its old setpoint: either
    # way the heave thrusters work again against the 0.98 N of net weight or the 1 m offset
    t_back, _ = applied.wait_for(lambda w: bool(np.any(w.tau)), timeout=20)
    back_ms = (t_back - t0) / 1e6
    print(f"controller {how}: zero thrust {zero_ms:.0f} ms after the fault (watchdog "
          f"{WRENCH_TIMEOUT * 1e3:.0f} ms), token gone after {gone_ms:.0f} ms (lease "
          f"{LEASE_S * 1e3:.0f} ms), thrust back {back_ms:.0f} ms after the fault")  # fmt: skip
    # the plant's watchdog: zero from the first period whose wrench is older than the timeout;
    # the headroom is the period and the plant's wake-up on a busy machine
    within("zero thrust after the fault", zero_ms, WRENCH_TIMEOUT * 1e3, 25.0)
    _within_lease(how, gone_ms)
    assert plant.proc.poll() is None  # the plant never restarted
    # -v names each late period, with how old the newest wrench was
    assert re.search(r"realtime: period \d+ late: the newest wrench is for the state "
                     r"\d+\.\d ms older", plant.log())  # fmt: skip


@pytest.mark.parametrize("how", ["kill", "stop"])
def test_plant_fault_is_noticed_and_a_new_plant_is_followed(
    how: str, spawn: Any, net: Any, session: Any, alive: Any, inbox: Any
) -> None:
    states = inbox(net.keys.state, VehicleState.from_bytes)
    ctrl, plant, applied = _start_loop(spawn, net, session, alive, inbox)
    t0 = time.monotonic_ns()
    plant.signal(signal.SIGKILL if how == "kill" else signal.SIGSTOP)
    alive.wait("plant", present=False, timeout=10)
    gone_ms = (time.monotonic_ns() - t0) / 1e6
    if how == "kill":
        plant = spawn("plant_service", *net.vehicle_args(), "--mode", "realtime", "--rate", "100")
    else:
        plant.signal(signal.SIGCONT)
    alive.wait("plant", timeout=20)
    t_back, w = applied.wait_for(lambda w: w.stamp_ns > t0 and _busy(w), timeout=20)
    back_ms = (t_back - t0) / 1e6
    # after the fault the state stream is regular again: no burst of catch-up states
    stamps = []
    while len(stamps) < 50:
        stamps.append(states.wait_for(lambda s: s.stamp_ns > w.stamp_ns)[1].stamp_ns)
    periods = np.diff(stamps) / 1e6
    print(f"plant {how}: token gone after {gone_ms:.0f} ms, the controller drives the "
          f"{'new' if how == 'kill' else 'resumed'} plant {back_ms:.0f} ms after the fault; "
          f"periods after: median {np.median(periods):.2f} ms, "
          f"min {periods.min():.2f} ms")  # fmt: skip
    _within_lease(how, gone_ms)
    assert np.median(periods) == pytest.approx(10.0, abs=SLACK * 0.5), periods
    # A catch-up burst after the ~1 s fault would be ~100 states at once; the plant skips
    # instead. A hiccup of a few periods on a busy machine is caught up by design
    # (plant_service.service._MAX_BEHIND): a run of that many short periods at most, once per
    # hiccup.
    burst = _longest_run(periods < 2.0)
    assert burst <= _MAX_BEHIND, f"{burst} states in a row under 2 ms apart: {periods.round(1)}"
    assert ctrl.proc.poll() is None  # the controller never restarted
