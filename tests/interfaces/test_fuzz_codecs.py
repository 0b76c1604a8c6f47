"""10,000 hostile payloads per input type through the strict decoders and the controller loop."""

from __future__ import annotations

import contextlib
import itertools

import numpy as np
import pytest
from fuzz import hostile

from dp_service.configs import load_controller_config
from dp_service.loop import ControllerLoop, LoopSettings, SetpointLimits
from interfaces.errors import EncodingError, RejectReason
from interfaces.messages import Setpoint, VehicleState, Wrench

N = 10_000
DECODERS = {"state": VehicleState, "wrench": Wrench, "setpoint": Setpoint}


@pytest.mark.parametrize("kind", sorted(DECODERS))
def test_decoders_reject_with_a_reason_and_never_raise_anything_else(kind: str) -> None:
    cls = DECODERS[kind]
    reasons: dict[str, int] = {}
    accepted = 0
    for payload, label in hostile(kind, N, seed=1):
        try:
            msg = cls.from_bytes(payload)
        except EncodingError as e:
            assert label != "valid", f"a valid payload was refused: {e}"
            assert isinstance(e.reason, RejectReason)
            assert str(e).startswith(cls.ros_type)
            reasons[e.reason.value] = reasons.get(e.reason.value, 0) + 1
            continue
        assert label != "reject", f"{len(payload)} bytes accepted: {payload[:40]!r}"
        accepted += 1
        for name in ("eta", "nu", "tau", "eta_d"):
            if hasattr(msg, name):
                assert np.isfinite(getattr(msg, name)).all()
    expected = {"truncated", "too_long", "wrong_type", "non_finite", "bad_header"}
    if kind != "wrench":
        expected.add("bad_quaternion")
    assert expected <= set(reasons), reasons
    assert sum(reasons.values()) + accepted == N


def test_the_controller_loop_survives_every_decodable_hostile_state_and_setpoint() -> None:
    cfg = load_controller_config("bluerov2_heavy")
    loop = ControllerLoop(
        cfg, LoopSettings(setpoint_limits=SetpointLimits(z_min=-1.0, z_max=100.0))
    )
    assert cfg.tau_min is not None and cfg.tau_max is not None
    answered = 0
    states = hostile("state", N, seed=2, stamps=itertools.count(0, 10_000_000))
    setpoints = hostile("setpoint", N, seed=3)
    for (sp, _), (st, _) in zip(setpoints, states, strict=True):
        with contextlib.suppress(EncodingError):
            loop.on_setpoint(Setpoint.from_bytes(sp))
        try:
            state = VehicleState.from_bytes(st)
        except EncodingError:
            continue
        out = loop.on_state(state)
        if out is None:
            continue
        answered += 1
        tau = out.wrench.tau
        assert np.isfinite(tau).all()
        assert (tau >= cfg.tau_min).all() and (tau <= cfg.tau_max).all()
        assert (
            np.isfinite(loop.estimates.theta_hat).all()
            and np.isfinite(loop.estimates.tau_d_hat).all()
        )
    counts = dict(zip(*loop.rejects.as_lists(), strict=True))
    assert answered > 1000
    assert counts.get("implausible_state", 0) > 0 and counts.get("setpoint_out_of_bounds", 0) > 0
    assert counts.get("stamp_not_increasing", 0) + counts.get("stamp_jump", 0) > 0
