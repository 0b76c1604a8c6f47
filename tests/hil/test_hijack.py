"""One plant, one controller per namespace: intruder processes on a running realtime loop.

A second process publishes plausible states on ``{ns}/state`` with a later timeline and another
answers every state with its own wrench, both declaring the role tokens of what they impersonate
and their own source ids. The controller keeps following the real plant, the plant applies only
the real controller's wrenches, and both count what they refused.
"""

from __future__ import annotations

import json
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from interfaces.messages import ControllerStatus, Setpoint, VehicleState, Wrench

pytestmark = pytest.mark.integration

INTRUDER_TAU = 77.0  # N of surge: inside the thruster limits, so the plant would apply it as is


def _sent(proc: Any) -> int:
    out = proc.log()
    assert "ready" in out, out
    return int(out.rsplit("sent ", 1)[1].split()[0])


def test_a_second_plant_and_a_second_controller_are_refused_and_counted(
    spawn: Any, net: Any, session: Any, alive: Any, inbox: Any, tmp_path: Path
) -> None:
    applied = inbox(net.keys.applied_wrench, Wrench.from_bytes)
    status = inbox(net.keys.controller_status, ControllerStatus.from_bytes)
    states = inbox(net.keys.state, VehicleState.from_bytes)
    summary = tmp_path / "plant.json"
    ctrl = spawn("dp_service", *net.service_args())
    plant = spawn("plant_service", *net.service_args(), "--mode", "realtime", "--rate", "100",
                  "--steps", "1500", "--summary", str(summary))  # fmt: skip
    alive.wait("controller")
    alive.wait("plant")
    session.put(net.keys.setpoint, Setpoint(stamp_ns=0, eta_d=[0, 0, 1.0, 1, 0, 0, 0]).to_bytes())
    applied.wait_for(lambda w: abs(float(w.tau[2])) > 5.0)
    forger = spawn("tests.intruder", "states", net.keys.namespace, net.endpoint, "--ahead", "5")
    answerer = spawn("tests.intruder", "wrenches", net.keys.namespace, net.endpoint,
                     "--tau", str(INTRUDER_TAU), "0", "0", "0", "0", "0")  # fmt: skip
    assert forger.wait(60) == 0, forger.log()
    assert answerer.wait(60) == 0, answerer.log()
    forged, answered = _sent(forger), _sent(answerer)
    assert plant.proc.poll() is None, "the plant ended before the intruders did: make it longer"
    assert plant.wait(60) == 0, plant.log()
    _, last = status.wait_for(lambda m: m.steps >= 1400, timeout=30)
    while not status.q.empty():
        last = status.q.get()[1]
    ctrl.signal(signal.SIGINT)
    assert ctrl.wait(30) == 0
    fig = json.loads(summary.read_text())
    reasons = dict(zip(last.reject_reasons, last.reject_counts, strict=True))
    taus = np.array([w.tau for _, w in iter(lambda: applied.q.get() if not applied.q.empty()
                                            else None, None)])  # fmt: skip
    real = [
        st
        for _, st in iter(lambda: states.q.get() if not states.q.empty() else None, None)
        if st.eta[0] < 2.0
    ]  # the forged states sit at x = 3 m
    print(f"intruders: {forged} forged states, {answered} foreign wrenches; controller refused "
          f"{reasons.get('foreign_state_source', 0)} states, rejects {reasons}; plant refused "
          f"{fig['rejected'].get('foreign_wrench_source', 0)} wrenches, applied {len(taus)}, "
          f"zero-thrust periods {fig['zero_thrust_periods']}, late {fig['late_periods']}; "
          f"final position {np.round(real[-1].eta[:3], 4).tolist()}")  # fmt: skip
    assert forged > 100 and answered > 100
    # the controller followed the real plant all along: every forged state refused, none of the
    # real ones rejected for its timeline
    assert reasons.get("foreign_state_source") == forged
    assert "stamp_not_increasing" not in reasons and "stamp_jump" not in reasons
    assert last.steps >= 1400
    # the plant applied the real controller's wrenches only
    assert fig["rejected"].get("foreign_wrench_source") == answered
    assert len(fig["wrench_sources"]["refused_sources"]) == 1
    assert len(taus) >= 1400 and not np.any(np.isclose(taus[:, 0], INTRUDER_TAU))
    assert fig["zero_thrust_periods"] <= 3  # the first period, before the first wrench
    # no drift: the vehicle holds the setpoint (0, 0, 1) m
    assert np.hypot(*real[-1].eta[:2]) < 0.02 and abs(real[-1].eta[2] - 1.0) < 0.05
    # each refusal is logged once, then at most a line per 10 s
    assert ctrl.log().count("refused a state from a second source") <= 2
    assert plant.log().count("refused a wrench from a second source") <= 2
