"""Hostile input on every key the services subscribe to, while a realtime loop runs.

10,000 payloads each on state, setpoint and reset (dp-service's inputs) and on wrench
(plant-service's input), plus wrenches that answer real states with absurd forces. Nothing
crashes or hangs, every rejection dp-service sees is counted by reason, the loop keeps its rate,
and the vehicle never gets a non-finite or out-of-limit wrench. dp-service sees at most the
newest ``INPUT_QUEUE`` setpoints and reset puts per period (Zenoh drops the rest of a flood), so
after the flood one payload of each rejection reason is put alone and must be counted. This
test's session is a second source of states and wrenches beside the live plant and controller:
each of its states and wrenches is refused as such before it is decoded
(``foreign_state_source``, ``foreign_wrench_source``); decoding them is the codec fuzz tests'
part (tests/interfaces/test_fuzz_codecs.py).
"""

from __future__ import annotations

import json
import signal
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fuzz import hostile
from support import SLACK, within

from dp_service.service import RESET_PAYLOADS
from interfaces.errors import EncodingError
from interfaces.messages import ControllerStatus, Setpoint, VehicleState, Wrench
from physics.vehicle import load_vehicle

pytestmark = pytest.mark.integration

N = 10_000


def test_hostile_payloads_on_every_input_key(spawn: Any, net: Any, session: Any, alive: Any,
                                             inbox: Any, tmp_path: Path) -> None:  # fmt: skip
    import zenoh

    applied = inbox(net.keys.applied_wrench, Wrench.from_bytes)
    status = inbox(net.keys.controller_status, ControllerStatus.from_bytes)
    latest = {"stamp": 0}
    got_state = threading.Event()

    def on_state(sample: Any) -> None:
        latest["stamp"] = VehicleState.from_bytes(bytes(sample.payload)).stamp_ns
        got_state.set()

    # only the plant's states, not this test's own hostile ones
    _sub = session.declare_subscriber(
        net.keys.state, on_state, allowed_origin=zenoh.Locality.REMOTE
    )
    summary = tmp_path / "plant.json"
    ctrl = spawn("dp_service", *net.service_args(), "--status-rate", "0")
    plant = spawn("plant_service", *net.service_args(), "--mode", "realtime", "--rate", "100",
                  "--steps", "2000", "--summary", str(summary))  # fmt: skip
    alive.wait("controller")
    alive.wait("plant")
    assert got_state.wait(20)
    block = {"congestion_control": zenoh.CongestionControl.BLOCK}
    pubs = {k: session.declare_publisher(getattr(net.keys, k), **block)
            for k in ("state", "setpoint", "reset", "wrench")}  # fmt: skip
    must_reject = {k: 0 for k in pubs}
    one_of_each: dict[str, tuple[str, bytes]] = {}  # rejection reason -> (key, payload)
    for kind, pub in pubs.items():
        for payload, label in hostile(kind, N, seed=hash(kind) % 1000):
            pub.put(payload)
            must_reject[kind] += label == "reject"
            if kind in ("setpoint", "reset"):
                reason = _reason(kind, payload)
                if reason is not None:
                    one_of_each.setdefault(reason, (kind, payload))
    assert {"truncated", "too_long", "wrong_type", "non_finite", "bad_quaternion", "bad_header",
            "bad_reset"} <= set(one_of_each)  # fmt: skip
    # each alone, after the controller has answered two more states: it sees each
    for reason, (kind, payload) in sorted(one_of_each.items()):
        _, newest = status.next()
        while not status.q.empty():
            newest = status.q.get()[1]
        _, base = status.wait_for(lambda m, n=newest.steps + 2: m.steps >= n, timeout=30)
        pubs[kind].put(payload)
        before = _count(base, reason)
        status.wait_for(lambda m, r=reason, c=before: _count(m, r) > c, timeout=30)
    # wrenches that answer a real state, with absurd but finite forces: the plant must clip them
    for i in range(2000):
        tau = [1e30 if i % 2 else -1e30, 5e3, -5e3, 1e6, -1e6, 1e9]
        pubs["wrench"].put(Wrench(stamp_ns=latest["stamp"], tau=tau).to_bytes())
    assert ctrl.proc.poll() is None and plant.proc.poll() is None
    assert plant.wait(120) == 0, plant.log()
    fig = json.loads(summary.read_text())
    _, last = status.wait_for(lambda m: m.steps >= 1900, timeout=30)
    while not status.q.empty():
        last = status.q.get()[1]
    ctrl.signal(signal.SIGINT)
    assert ctrl.wait(30) == 0
    reasons = dict(zip(last.reject_reasons, last.reject_counts, strict=True))
    inputs = must_reject["setpoint"] + must_reject["reset"]
    print(
        f"dp-service rejected {last.rejected_total} ({N} foreign states, at most {inputs} "
        f"setpoints and resets): {reasons}"
    )
    print(f"plant-service rejected {fig['rejected_total']} (must: {must_reject['wrench']}): "
          f"{fig['rejected']}; stale wrenches {fig['stale_wrenches']}; late periods "
          f"{fig['late_periods']} of {fig['steps']}")  # fmt: skip
    input_rejects = last.rejected_total - reasons["foreign_state_source"]
    assert len(one_of_each) <= input_rejects <= inputs + len(one_of_each)
    assert set(one_of_each) <= set(reasons)
    assert fig["rejected_total"] >= must_reject["wrench"]
    # this session is not the source the services follow: every state and wrench of it refused
    assert reasons["foreign_state_source"] == N
    assert fig["rejected"] == {"foreign_wrench_source": N + 2000}
    # the loop kept its rate (the schedule is absolute: 2001 states in about 20 s of wall time)
    # and most periods got their wrench in time despite the flood of 42,000 payloads
    assert fig["steps"] == 2001
    assert fig["wall_time_s"] >= 19.0, fig
    within("the plant's wall time for 2000 periods", fig["wall_time_s"], 20.0, 1.0, "s")
    assert fig["late_periods"] <= min(0.15 * SLACK, 0.5) * fig["steps"], fig
    # every wrench the vehicle applied was finite and inside the thruster limits
    veh = load_vehicle("bluerov2_heavy")
    taus = []
    while not applied.q.empty():
        taus.append(applied.q.get()[1].tau)
    taus_a = np.array(taus)
    assert len(taus_a) >= 2000, (len(taus_a), fig)
    assert np.isfinite(taus_a).all()
    assert (taus_a >= veh.tau_min - 1e-9).all() and (taus_a <= veh.tau_max + 1e-9).all()
    assert "Traceback" not in ctrl.log() and "Traceback" not in plant.log()


def _reason(kind: str, payload: bytes) -> str | None:
    """Why dp-service rejects this setpoint or reset put, or None if it takes it."""
    if kind == "reset":
        return None if payload in RESET_PAYLOADS else "bad_reset"
    try:
        Setpoint.from_bytes(payload)
    except EncodingError as e:
        return str(e.reason)
    return None


def _count(status: ControllerStatus, reason: str) -> int:
    return dict(zip(status.reject_reasons, status.reject_counts, strict=True)).get(reason, 0)
