"""ControllerLoop: dt from stamps, re-sent and hostile states, timeline restarts, setpoint
bounds."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dp_service.configs import load_controller_config
from dp_service.loop import ControllerLoop, LoopSettings, SetpointLimits
from interfaces.errors import ConfigError
from interfaces.messages import BridgeStatus, Setpoint, VehicleState
from physics.quaternion import quat_from_euler
from physics.scenario import SetpointStep

T = 10_000_000  # 100 Hz, ns
LEVEL = [1.0, 0.0, 0.0, 0.0]


def _st(stamp: int, p: tuple[float, float, float] = (0.0, 0.0, 0.0),
        nu: tuple[float, ...] = (0.0,) * 6) -> VehicleState:  # fmt: skip
    return VehicleState(stamp_ns=stamp, eta=[*p, *LEVEL], nu=list(nu))


@pytest.fixture
def loop() -> ControllerLoop:
    return ControllerLoop(load_controller_config("bluerov2_heavy"), LoopSettings(rate_hz=100.0))


def test_holds_the_first_pose_and_takes_dt_from_stamps(loop: ControllerLoop) -> None:
    a = loop.on_state(_st(5 * T, (1.0, 2.0, 3.0)))
    assert a is not None and a.dt == pytest.approx(0.01)
    np.testing.assert_array_equal(loop.eta_d, [1.0, 2.0, 3.0, *LEVEL])
    b = loop.on_state(_st(8 * T, (1.0, 2.0, 3.0)))
    assert b is not None and b.dt == pytest.approx(0.03)
    c = loop.on_state(_st(8 * T + 1000, (1.0, 2.0, 3.0)))  # 1 us later: clamped up to 0.2 T
    assert c is not None and c.dt == pytest.approx(0.002)
    d = loop.on_state(_st(8 * T + 1000 + 9 * T))  # 90 ms: clamped down to 5 T
    assert d is not None and d.dt == pytest.approx(0.05)
    assert loop.steps == 4 and loop.rejects.total == 0


def test_a_re_sent_state_gets_the_same_answer_without_a_new_step(loop: ControllerLoop) -> None:
    a = loop.on_state(_st(0, (0.5, 0.0, 0.0), (0.1, 0, 0, 0, 0, 0)))
    est = loop.estimates
    again = loop.on_state(_st(0, (0.5, 0.0, 0.0), (0.1, 0, 0, 0, 0, 0)))
    assert a is not None and again is not None
    assert again.wrench is a.wrench and again.diagnostics is None
    assert loop.estimates is est and loop.steps == 1


def test_backwards_and_far_future_stamps_are_rejected_then_a_restart_is_followed(
    loop: ControllerLoop,
) -> None:
    for k in range(5):
        assert loop.on_state(_st((100 + k) * T)) is not None
    assert loop.on_state(_st(50 * T)) is None
    assert loop.last_rejection.startswith("stamp_not_increasing")
    assert loop.on_state(_st(10**15)) is None  # 11 days ahead
    assert loop.last_rejection.startswith("stamp_jump")
    assert loop.on_state(_st(105 * T)) is not None  # the real stream goes on
    # a restarted plant counts from 0 again: after three consistent states the loop follows it
    assert loop.on_state(_st(0)) is None
    assert loop.on_state(_st(T)) is None
    out = loop.on_state(_st(2 * T))
    assert out is not None and out.dt == pytest.approx(0.01)
    assert loop.on_state(_st(3 * T)) is not None
    reasons = dict(zip(*loop.rejects.as_lists(), strict=True))
    assert reasons == {"stamp_not_increasing": 3, "stamp_jump": 1}


def test_implausible_states_are_rejected(loop: ControllerLoop) -> None:
    assert loop.on_state(_st(0, (2e4, 0.0, 0.0))) is None
    assert "implausible_state: |p| = 2e+04 m" in loop.last_rejection
    assert loop.on_state(_st(T, nu=(30.0, 0, 0, 0, 0, 0))) is None
    assert loop.on_state(_st(2 * T, nu=(0, 0, 0, 0, 0, 1e6))) is None
    assert loop.rejects.count("implausible_state") == 3 and loop.steps == 0


def test_huge_finite_inputs_inside_the_plausibility_bounds_give_a_finite_limited_wrench(
    loop: ControllerLoop,
) -> None:
    out = loop.on_state(_st(0, (7e3, -7e3, 0.0), (11.0, -11.0, 11.0, 11.0, -11.0, 11.0)))
    assert out is not None and np.isfinite(out.wrench.tau).all()
    cfg = loop.controller
    assert cfg.tau_min is not None and cfg.tau_max is not None
    assert (out.wrench.tau >= cfg.tau_min).all() and (out.wrench.tau <= cfg.tau_max).all()


def test_schedule_applies_by_scenario_time(loop: ControllerLoop) -> None:
    q = quat_from_euler(0.0, 0.0, 1.0)
    lp = ControllerLoop(loop.controller, LoopSettings(schedule=(
        SetpointStep(0.0, np.array([0.0, 0, 0, *LEVEL])),
        SetpointStep(0.05, np.array([1.0, 0, 0, *q])))))  # fmt: skip
    for k in range(5):
        lp.on_state(_st(1000 * T + k * T))
    assert lp.eta_d is not None and lp.eta_d[0] == 0.0
    lp.on_state(_st(1005 * T))
    np.testing.assert_array_equal(lp.eta_d, [1.0, 0, 0, *q])


def test_setpoints_outside_the_limits_are_refused_and_counted() -> None:
    lim = SetpointLimits(z_min=-1.0, z_max=50.0, radius_max=100.0, tilt_max_deg=60.0)
    lp = ControllerLoop(load_controller_config("bluerov2_heavy"), LoopSettings(setpoint_limits=lim))
    ok = Setpoint(stamp_ns=0, eta_d=[1.0, 2.0, 3.0, *quat_from_euler(0.5, 0.5, 3.0)])
    assert lp.on_setpoint(ok) is None
    for eta_d, why in [
        ([0, 0, 60.0, *LEVEL], "below z_max = 50"),
        ([0, 0, -2.0, *LEVEL], "above z_min = -1"),
        ([90.0, 90.0, 0, *LEVEL], "exceeds radius_max = 100"),
        ([0, 0, 0, *quat_from_euler(0.0, np.radians(90.0), 0.0)], "tilt 90.0 deg exceeds"),
    ]:
        reason = lp.on_setpoint(Setpoint(stamp_ns=0, eta_d=eta_d))
        assert reason is not None and why in reason
    np.testing.assert_array_equal(lp.eta_d, ok.eta_d)
    assert lp.rejects.count("setpoint_out_of_bounds") == 4


def test_a_scheduled_setpoint_out_of_bounds_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="scheduled setpoint at t = 2 s is out of bounds: depth"):
        LoopSettings(setpoint_limits=SetpointLimits(z_max=10.0),
                     schedule=(SetpointStep(2.0, np.array([0, 0, 20.0, *LEVEL])),))  # fmt: skip


def test_setpoint_limits_from_toml_name_the_field(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_text("[setpoint_limits]\nz_min = 5.0\nz_max = 1.0\n")
    with pytest.raises(
        ConfigError, match=r"c.toml: \[setpoint_limits\] z_min: expected z_min < z_max"
    ):
        SetpointLimits.from_toml(p)
    p.write_text("[setpoint_limits]\ndepth = 5.0\n")
    with pytest.raises(ConfigError, match=r"\[setpoint_limits\] depth: unknown key"):
        SetpointLimits.from_toml(p)
    p.write_text('[setpoint_limits]\nz_max = "deep"\n')
    with pytest.raises(ConfigError, match=r"z_max: expected a finite number, got 'deep'"):
        SetpointLimits.from_toml(p)


def test_a_restarted_lockstep_plant_re_sending_state_zero_is_followed(loop: ControllerLoop) -> None:
    for k in range(50):
        assert loop.on_state(_st(k * T)) is not None
    # the new plant publishes state 0 and re-sends it every second until it is answered
    assert loop.on_state(_st(0)) is None
    assert loop.on_state(_st(0)) is None
    out = loop.on_state(_st(0))
    assert out is not None and out.wrench.stamp_ns == 0
    assert loop.on_state(_st(T)) is not None


def _bridge(t: float, output: str = "active", *, armed: bool = True, dry_run: bool = False,
            reason: str = "") -> BridgeStatus:  # fmt: skip
    return BridgeStatus(stamp_ns=round(t * 1e9), link="up", output=output, reason=reason,
                        armed=armed, dry_run=dry_run)  # fmt: skip


def _wind_up(loop: ControllerLoop, k0: int, n: int = 20) -> None:
    for k in range(k0, k0 + n):
        assert loop.on_state(_st(k * T, (0.5, -0.3, 0.2), (0.3, 0.2, 0.1, 0.2, 0.1, 0.3)))


def test_the_estimates_reset_when_the_bridge_drives_the_vehicle_again(
    loop: ControllerLoop,
) -> None:
    assert loop.driving is None and loop.settings.resume_reset_after_s == 1.0
    assert loop.on_bridge_status(_bridge(0.0)) is None  # driven from the first status: no reset
    _wind_up(loop, 0)
    wound = loop.estimates
    assert np.abs(wound.tau_d_hat).max() > 1e-3
    for t, off in ((1.0, _bridge(1.0, armed=False)), (2.0, _bridge(2.0, "neutral", reason="x")),
                   (3.0, _bridge(3.0, "stopped", reason="link_lost"))):  # fmt: skip
        assert loop.on_bridge_status(off) is None and loop.driving is False, t
        assert loop.estimates is wound  # not driven: nothing resets yet
    assert loop.on_bridge_status(_bridge(3.5)) == (
        "the bridge drives the vehicle again after 2.5 s"
    )  # timed from the first of them
    assert not np.any(loop.estimates.theta_hat) and not np.any(loop.estimates.tau_d_hat)
    _wind_up(loop, 20)
    assert loop.on_bridge_status(_bridge(4.5)) is None  # still driven: the estimates stay
    assert np.abs(loop.estimates.tau_d_hat).max() > 1e-3
    assert ControllerLoop.not_driving_reason(_bridge(0.0, "neutral", reason="wrong_mode")) == (
        "output neutral (wrong_mode)"
    )


def test_a_short_gap_in_driving_keeps_what_was_learnt(loop: ControllerLoop) -> None:
    _wind_up(loop, 0)
    wound = loop.estimates
    assert loop.on_bridge_status(_bridge(5.0, "neutral", reason="wrench_timeout")) is None
    assert loop.on_bridge_status(_bridge(5.999)) is None  # under resume_reset_after_s
    assert loop.estimates is wound and loop.driving is True
    assert loop.on_bridge_status(_bridge(7.0, armed=False)) is None
    assert loop.on_bridge_status(_bridge(8.0)) is not None  # exactly the threshold: reset


def test_a_bridge_on_a_new_clock_counts_as_a_long_gap(loop: ControllerLoop) -> None:
    assert loop.on_bridge_status(_bridge(100.0)) is None
    _wind_up(loop, 0)
    # the bridge restarted (another host, a reboot): its stamps start again from far less
    assert loop.on_bridge_status(_bridge(2.0)) == (
        "a new bridge drives the vehicle (its clock restarted)"
    )
    assert not np.any(loop.estimates.tau_d_hat)
    _wind_up(loop, 20)
    assert loop.on_bridge_status(_bridge(1.0, armed=False)) is None  # back again, not driving
    assert loop.on_bridge_status(_bridge(1.2)) is not None  # the gap is unknown: long
    assert loop.on_bridge_status(_bridge(1.3, armed=False)) is None
    assert loop.on_bridge_status(_bridge(1.5)) is None  # a known 0.2 s: kept


def test_a_dry_run_bridge_never_counts_as_driving(loop: ControllerLoop) -> None:
    assert loop.on_bridge_status(_bridge(0.0, armed=False, dry_run=True)) is None
    _wind_up(loop, 0)
    assert loop.on_bridge_status(_bridge(9.0, dry_run=True)) is None
    assert loop.driving is False and np.abs(loop.estimates.tau_d_hat).max() > 1e-3
    assert ControllerLoop.not_driving_reason(_bridge(0.0, dry_run=True)) == "dry run"


def _schedule_loop(**kw: Any) -> ControllerLoop:
    q = quat_from_euler(0.0, 0.0, 1.0)
    return ControllerLoop(load_controller_config("bluerov2_heavy"), LoopSettings(schedule=(
        SetpointStep(0.0, np.array([0.0, 0, 0, *LEVEL])),
        SetpointStep(12.0, np.array([1.0, 0, 0, *q]))), **kw))  # fmt: skip


def test_one_state_just_under_the_jump_limit_is_rejected_and_never_moves_the_schedule() -> None:
    lp = _schedule_loop()
    for k in range(200):  # 2 s
        assert lp.on_state(_st(k * T)) is not None
    assert lp.on_state(_st(199 * T + 9_900_000_000)) is None  # 9.9 s ahead: under 10 s
    assert lp.last_rejection.startswith("stamp_jump")
    for k in range(200, 400):  # the real plant goes on, on its own timeline
        assert lp.on_state(_st(k * T)) is not None
    assert lp.eta_d is not None and lp.eta_d[0] == 0.0  # the 12 s step has not fired at 4 s
    assert lp.rejects.as_lists() == (["stamp_jump"], [1])


def test_a_forward_jump_is_followed_on_liveliness_and_consistent_states_only() -> None:
    lp = _schedule_loop()
    for k in range(100):
        assert lp.on_state(_st(k * T)) is not None
    jump = 99 * T + 9_900_000_000
    lp.on_source_liveliness(False)  # the source's token went away
    for i in range(6):  # consistent, but without liveliness: never followed
        assert lp.on_state(_st(jump + i * T)) is None
    assert lp.eta_d is not None and lp.eta_d[0] == 0.0
    lp.on_source_liveliness(True)
    # the jumped run goes on: with liveliness the next consistent state completes the evidence
    out = lp.on_state(_st(jump + 6 * T))
    assert out is not None and out.dt == pytest.approx(0.01)  # the nominal dt, not a clamp
    # a gap (under max_stamp_jump_s) counts as scenario time: 10.89 s, the 12 s step still waits
    assert lp.eta_d[0] == 0.0
    assert lp.on_state(_st(jump + 7 * T)) is not None
    assert lp.rejects.count("stamp_jump") == 6


def test_a_gap_up_to_max_gap_periods_continues_the_timeline_a_longer_one_needs_evidence() -> None:
    lp = _schedule_loop()
    assert lp.on_state(_st(0)) is not None
    out = lp.on_state(_st(100 * T))  # 100 periods: a starved realtime plant, dt clamped to 5 T
    assert out is not None and out.dt == pytest.approx(0.05)
    assert lp.on_state(_st(201 * T)) is None  # 101 periods: a new timeline
    assert lp.on_state(_st(202 * T)) is None
    assert lp.on_state(_st(203 * T)) is not None  # resync_after = 3 consistent states
    # states that jump about among themselves are no evidence
    lp2 = _schedule_loop()
    assert lp2.on_state(_st(0)) is not None
    for i in range(10):
        assert lp2.on_state(_st((200 + 150 * i) * T)) is None
    assert lp2.rejects.count("stamp_jump") == 10


def test_a_restart_needs_liveliness_too() -> None:
    lp = _schedule_loop()
    for k in range(100, 110):
        assert lp.on_state(_st(k * T)) is not None
    lp.on_source_liveliness(False)
    for k in range(5):
        assert lp.on_state(_st(k * T)) is None
    lp.on_source_liveliness(True)
    assert lp.on_state(_st(5 * T)) is not None  # scenario time goes on from 0.09 s
    assert lp.on_state(_st(6 * T)) is not None
