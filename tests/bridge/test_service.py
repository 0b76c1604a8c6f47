"""The bridge's service module: actuator mapping, telemetry -> state, the core state machine, and
the Zenoh shell in process with a fake MAVLink link."""

from __future__ import annotations

import dataclasses
import math
import queue
import threading
import time
import uuid
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support import deadline

from ardusub_sim import firmware as fw
from bridge.ardusub import Mixer, mix, motor_pwm
from bridge.config import BridgeConfig, PilotTransport, PositionSource, config_from_dict
from bridge.core import BridgeCore, LinkState, OutputState, Reason, VehicleHeartbeat
from bridge.joystick import (
    inputs_from_rc_override,
    manual_control_from_inputs,
    rc_override_from_inputs,
)
from bridge.link import mavutil_v2
from bridge.mappers import (
    ActuatorCommand,
    ManualControlOut,
    PilotMapper,
    RcOverrideOut,
    ThrusterMapper,
    check_actuator_messages,
    make_mapper,
)
from bridge.mavlink_ids import RC_IGNORE
from bridge.pilot_inverse import pilot_inputs_for_thrusts, realizable_forces
from bridge.service import BridgeService, status_key
from bridge.telemetry import (
    Attitude,
    LocalPosition,
    OdometryFix,
    TelemetryError,
    TelemetryFusion,
    odometry_of,
)
from interfaces.allocation import allocate
from interfaces.keys import Keys, Role
from interfaces.messages import BridgeStatus, ThrusterCommand, Wrench
from interfaces.quaternion import quat_from_euler, rotation_matrix
from interfaces.session import SessionSettings, free_tcp_port, zenoh_config
from interfaces.t200 import t200_curve

MS = 1_000_000  # ns


@pytest.fixture(scope="module")
def cfg() -> BridgeConfig:
    return config_from_dict({})


@pytest.fixture(scope="module")
def pilot(cfg: BridgeConfig) -> PilotMapper:
    m = make_mapper(cfg.vehicle, cfg.output)
    assert isinstance(m, PilotMapper)
    return m


def _with(cfg: BridgeConfig, **output: Any) -> BridgeConfig:
    pilot = dataclasses.replace(cfg.output.pilot, **output.pop("pilot", {}))
    thrusters = dataclasses.replace(cfg.output.thrusters, **output.pop("thrusters", {}))
    out = dataclasses.replace(cfg.output, pilot=pilot, thrusters=thrusters, **output)
    return dataclasses.replace(cfg, output=out)


def _ardusub_channels(mc: ManualControlOut, gain: float) -> list[int]:
    """RC channels 1..6 ArduSub's joystick.cpp makes of MANUAL_CONTROL (independent oracle)."""
    rpy, thr = 0.4 * gain, 0.8 * gain
    base = int(1500 - 500 * thr)

    def c(v: float) -> int:
        return min(max(int(v), 1100), 1900)  # constrain_int16 of a float: truncation

    return [1500, 1500, c(mc.z * thr + base), c(mc.r * rpy + 1500), c(mc.x * rpy + 1500),
            c(mc.y * rpy + 1500)]  # fmt: skip


def _channels(cmd: ActuatorCommand, gain: float = 1.0) -> list[int]:
    channels = [1500] * 6
    for m in cmd.messages:
        if isinstance(m, ManualControlOut):
            channels = _ardusub_channels(m, gain)
        else:
            channels = [c if c != RC_IGNORE else channels[i]
                        for i, c in enumerate(m.channels[:6])]  # fmt: skip
    return channels


def _through_ardusub(cmd: ActuatorCommand, cfg: BridgeConfig, gain: float = 1.0) -> np.ndarray:
    """The wrench ArduSub makes of a pilot command: channels -> inputs -> mixer -> T200 -> B f."""
    B = cfg.vehicle.B_config
    mixer = Mixer.vectored_6dof(B)
    pwm = motor_pwm(mix(inputs_from_rc_override(_channels(cmd, gain)), mixer), quantize=True)
    return np.asarray(B @ (mixer.sense * t200_curve(16.0).pwm_to_force(pwm)))


# --- pilot mode -----------------------------------------------------------------------------------

FEASIBLE = [
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [20.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [0.0, -15.0, 8.0, 0.0, 0.0, 0.0],
    [5.0, 5.0, -10.0, 0.6, -1.3, 0.4],
    [0.0, 0.0, 0.0, 0.0, 1.32, 0.0],  # the restoring moment at 90 deg pitch
    [-30.0, 10.0, 20.0, -1.0, 2.0, -2.0],
]


@pytest.mark.parametrize("tau", FEASIBLE)
def test_pilot_command_gives_the_wrench_through_ardusub(
    tau: list[float], cfg: BridgeConfig, pilot: PilotMapper
) -> None:
    cmd = pilot.command(np.array(tau))
    mc, rc = cmd.messages
    assert isinstance(mc, ManualControlOut) and isinstance(rc, RcOverrideOut)
    assert rc.channels[2:] == (RC_IGNORE,) * 16  # only pitch and roll ride on the override
    achieved = _through_ardusub(cmd, cfg)
    np.testing.assert_allclose(cmd.tau_achieved, achieved, atol=1e-9)  # the record is honest
    # integer message fields quantise inputs to 1/1000 (x y r), 1/500 (z) and 1/400 (ch 1, 2)
    np.testing.assert_allclose(achieved, tau, atol=0.6)
    assert achieved[3:] == pytest.approx(tau[3:], abs=0.06)
    assert cmd.tau_requested.tolist() == tau
    assert cmd.saturated == (False,) * 8
    np.testing.assert_allclose(cmd.tau_achieved, cfg.vehicle.B_config @ cmd.force, atol=1e-12)


def test_neutral_is_centred_sticks_and_1500_us(pilot: PilotMapper) -> None:
    n = pilot.neutral()
    assert n.neutral and pilot.command(np.zeros(6)).messages == n.messages
    assert n.messages == (ManualControlOut(0, 0, 500, 0),
                          RcOverrideOut((1500, 1500) + (RC_IGNORE,) * 16))  # fmt: skip
    assert n.pwm.tolist() == [1500.0] * 8
    assert n.force.tolist() == [0.0] * 8 and n.tau_achieved.tolist() == [0.0] * 6


def test_an_impossible_wrench_saturates_within_every_limit(cfg: BridgeConfig,
                                                           pilot: PilotMapper) -> None:  # fmt: skip
    tau = np.array([500.0, -400.0, 300.0, 40.0, -30.0, 25.0])
    cmd = pilot.command(tau)
    check_actuator_messages(cmd.messages)
    assert any(cmd.saturated)
    assert np.isfinite(cmd.tau_achieved).all()
    assert ((cmd.pwm >= 1100) & (cmd.pwm <= 1900)).all()
    np.testing.assert_allclose(cmd.tau_achieved, _through_ardusub(cmd, cfg), atol=1e-9)
    # the attitude axes keep priority: roll, pitch, yaw moments are as asked or at their edge
    assert np.linalg.norm(cmd.tau_achieved - tau) < np.linalg.norm(tau)


def test_command_rejects_non_finite_tau_and_leaves_its_input_alone(pilot: PilotMapper) -> None:
    tau = np.array([1.0, 2.0, 3.0, 0.1, 0.2, 0.3])
    before = tau.copy()
    pilot.command(tau)
    assert np.array_equal(tau, before) and tau.flags.writeable
    with pytest.raises(ValueError, match="tau"):
        pilot.command(np.array([1.0, math.nan, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match="tau"):
        pilot.command(np.zeros(5))


def test_joystick_gain_scales_manual_control_and_caps_what_can_be_sent(cfg: BridgeConfig) -> None:
    full = make_mapper(cfg.vehicle, cfg.output)
    half_cfg = _with(cfg, pilot={"joystick_gain": 0.5})
    half = make_mapper(half_cfg.vehicle, half_cfg.output)
    small = np.array([10.0, 0, 0, 0, 0, 0])
    a, b = full.command(small), half.command(small)
    assert isinstance(a.messages[0], ManualControlOut)
    assert isinstance(b.messages[0], ManualControlOut)
    assert abs(b.messages[0].x - 2 * a.messages[0].x) <= 3  # whole counts either side
    np.testing.assert_allclose(b.tau_achieved, _through_ardusub(b, cfg, gain=0.5), atol=1e-9)
    np.testing.assert_allclose(b.tau_achieved, small, atol=0.6)
    big = np.array([80.0, 0, 0, 0, 0, 0])  # needs a forward input above 0.5
    c = half.command(big)
    assert isinstance(c.messages[0], ManualControlOut) and c.messages[0].x == 1000
    assert c.tau_achieved[0] < 0.75 * full.command(big).tau_achieved[0]  # the cap shows


def test_rc_override_transport_carries_all_six_inputs(cfg: BridgeConfig) -> None:
    c2 = _with(cfg, pilot={"transport": PilotTransport.RC_OVERRIDE})
    m = make_mapper(c2.vehicle, c2.output)
    tau = np.array([5.0, 5.0, -10.0, 0.6, -1.3, 0.4])
    cmd = m.command(tau)
    (rc,) = cmd.messages
    assert isinstance(rc, RcOverrideOut) and rc.channels[6:] == (RC_IGNORE,) * 12
    assert all(1100 <= c <= 1900 for c in rc.channels[:6])
    np.testing.assert_allclose(cmd.tau_achieved, _through_ardusub(cmd, cfg), atol=1e-9)
    np.testing.assert_allclose(cmd.tau_achieved, tau, atol=0.6)
    assert m.neutral().messages == (RcOverrideOut((1500,) * 6 + (RC_IGNORE,) * 12),)


inputs6 = st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6).map(np.array)


@settings(max_examples=300, deadline=None)
@given(u=inputs6, scale=st.sampled_from([1.0, 0.01, 0.0013]),
       gain=st.sampled_from([1.0, 0.5, 0.37]))  # fmt: skip
def test_manual_control_lands_on_the_channels_rc_override_would_set(
    u: np.ndarray, scale: float, gain: float, cfg: BridgeConfig
) -> None:
    u = u * scale
    m = make_mapper(cfg.vehicle, _with(cfg, pilot={"joystick_gain": gain}).output)
    assert isinstance(m, PilotMapper)
    msgs, sent = m._manual_control(u.tolist())
    mc, rc = msgs
    assert isinstance(mc, ManualControlOut) and isinstance(rc, RcOverrideOut)
    target = list(rc_override_from_inputs(u))  # the pure core's channels for these inputs
    got = _ardusub_channels(mc, gain)
    got[0:2] = rc.channels[0:2]
    cap = int(1500 + 400 * gain)
    for axis in range(2, 6):  # throttle, yaw, forward, lateral: as asked, or at the gain's cap
        lo = int(1500 - 400 * gain) if axis != 2 else int(1500 - 500 * 0.8 * gain)
        assert got[axis] == min(max(target[axis], lo), cap) or (
            abs(target[axis] - 1500) > 400 * gain - 1 and abs(got[axis] - target[axis]) <= 400)
    assert got[0:2] == target[0:2]
    assert sent == inputs_from_rc_override(got).tolist()
    (rc6,), sent6 = m._rc_override(u.tolist())
    assert isinstance(rc6, RcOverrideOut) and rc6.channels[:6] == tuple(target)
    assert sent6 == inputs_from_rc_override(target).tolist()
    assert manual_control_from_inputs(np.zeros(6), gain=gain) == (0, 0, 500, 0)


@settings(max_examples=200, deadline=None)
@given(tau=st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
       scale=st.sampled_from([1.0, 40.0, 100.0]))  # fmt: skip
def test_the_fast_inverse_gives_the_pure_cores_inputs_or_defers_to_it(
    tau: list[float], scale: float, pilot: PilotMapper, cfg: BridgeConfig
) -> None:
    t = np.array(tau) * scale * np.array([1.0, 1.0, 1.0, 0.05, 0.05, 0.05])
    mixer = Mixer.vectored_6dof(cfg.vehicle.B_config)
    curve = t200_curve(16.0)
    f = realizable_forces(allocate(t, pilot.allocator).forces, curve, cfg.vehicle.B_config,
                          mixer=mixer)  # fmt: skip
    ref = pilot_inputs_for_thrusts(f, curve, mixer=mixer)
    u = pilot.reachable_inputs(f)
    if u is None:  # not exactly reachable: the core's least squares has a residual
        assert ref.residual_norm > 1e-9
        return
    forces = mixer.sense * curve.pwm_to_force(motor_pwm(mix(u, mixer)))
    np.testing.assert_allclose(forces, f, rtol=0, atol=1e-9)  # exact, as the core's
    np.testing.assert_allclose(forces, ref.forces, rtol=0, atol=1e-9)
    busy = np.abs(mix(u, mixer)) > 0.08  # outside the dead band the outputs are unique
    np.testing.assert_allclose(mix(u, mixer)[busy], ref.outputs[busy], rtol=0, atol=1e-12)


def test_the_fast_inverse_covers_typical_wrenches(pilot: PilotMapper, cfg: BridgeConfig) -> None:
    rng = np.random.default_rng(3)
    mixer = Mixer.vectored_6dof(cfg.vehicle.B_config)
    curve = t200_curve(16.0)
    hits = 0
    for _ in range(200):
        t = rng.normal(size=6) * [15.0, 15.0, 15.0, 0.8, 0.8, 0.8]
        f = realizable_forces(allocate(t, pilot.allocator).forces, curve, cfg.vehicle.B_config,
                              mixer=mixer)  # fmt: skip
        hits += pilot.reachable_inputs(f) is not None
    assert hits == 200


# --- thrusters mode -------------------------------------------------------------------------------


def test_thrusters_mode_puts_each_pwm_on_its_channel(cfg: BridgeConfig) -> None:
    channels = (11, 12, 13, 14, 15, 16, 17, 18)
    c2 = dataclasses.replace(_with(cfg, mode=cfg.output.mode.THRUSTERS,
                                   thrusters={"channels": channels}))  # fmt: skip
    m = make_mapper(c2.vehicle, c2.output)
    assert isinstance(m, ThrusterMapper)
    tau = np.array([20.0, -5.0, 10.0, 0.5, -1.0, 0.8])
    cmd = m.command(tau)
    (rc,) = cmd.messages
    assert isinstance(rc, RcOverrideOut)
    assert rc.channels[:10] == (RC_IGNORE,) * 10
    assert list(rc.channels[10:]) == cmd.pwm.tolist()
    assert all(float(p).is_integer() for p in cmd.pwm)
    sense = Mixer.vectored_6dof(cfg.vehicle.B_config).sense
    curve = t200_curve(16.0)
    np.testing.assert_allclose(cmd.force, sense * curve.pwm_to_force(cmd.pwm), atol=1e-12)
    np.testing.assert_allclose(cmd.tau_achieved, tau, atol=1.0)  # whole-us PWM
    assert m.neutral().messages == (RcOverrideOut((RC_IGNORE,) * 10 + (1500,) * 8),)


def test_thrusters_mode_clips_to_the_pwm_range_and_uses_the_given_sense(cfg: BridgeConfig) -> None:
    c2 = _with(cfg, mode=cfg.output.mode.THRUSTERS,
               thrusters={"sense": (1.0,) * 8, "pwm_min": 1300, "pwm_max": 1700})  # fmt: skip
    m = make_mapper(c2.vehicle, c2.output)
    cmd = m.command(np.array([300.0, 0, 200.0, 0, 0, 0]))
    assert ((cmd.pwm >= 1300) & (cmd.pwm <= 1700)).all() and any(cmd.saturated)
    curve = t200_curve(16.0)
    np.testing.assert_allclose(cmd.force, curve.pwm_to_force(cmd.pwm), atol=1e-12)  # sense +1


@pytest.mark.parametrize(
    ("messages", "match"),
    [
        ([ManualControlOut(1001, 0, 500, 0)], r"MANUAL_CONTROL x: expected an int in -1000\.\."),
        ([ManualControlOut(0, 0, -1, 0)], r"MANUAL_CONTROL z: expected an int in 0\.\.1000"),
        ([ManualControlOut(0, 0, 500, 0.5)], r"MANUAL_CONTROL r: expected an int"),  # type: ignore[arg-type]
        ([RcOverrideOut((0,) + (RC_IGNORE,) * 17)], r"channel 1: expected an int in 1100\.\.1900"),
        ([RcOverrideOut((RC_IGNORE, 2000) + (RC_IGNORE,) * 16)], r"channel 2: .* got 2000"),
        ([RcOverrideOut((1500,) * 8)], r"expected 18 channels, got 8"),
        (["x"], "expected ManualControlOut or RcOverrideOut, got str"),
    ],
)
def test_the_last_gate_refuses_out_of_limit_values(messages: list[Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        check_actuator_messages(messages)


# --- telemetry -> state ---------------------------------------------------------------------------


def _fusion(**kw: Any) -> TelemetryFusion:
    return TelemetryFusion(dataclasses.replace(config_from_dict({}).telemetry, **kw))


def _att(t_ms: int, q: Any = (1.0, 0.0, 0.0, 0.0), w: Any = (0.0, 0.0, 0.0)) -> Attitude:
    return Attitude(t_ms, tuple(float(v) for v in q), tuple(float(v) for v in w))  # type: ignore[arg-type]


def test_state_from_attitude_and_local_position_in_the_body_frame() -> None:
    f = _fusion()
    q = quat_from_euler(0.1, 0.4, 1.2)
    v_n = np.array([0.3, -0.2, 0.1])
    assert f.on_attitude(_att(1000, q), 0) is None  # no position yet
    f.on_local_position(LocalPosition(1005, (1.0, 2.0, 3.0), tuple(v_n.tolist())), 1 * MS)  # type: ignore[arg-type]
    st_ = f.on_attitude(_att(1020, q, (0.01, 0.02, 0.03)), 2 * MS)
    assert st_ is not None
    assert st_.stamp_ns == 1020 * MS  # time_boot_ms carried through
    np.testing.assert_allclose(st_.eta, [1.0, 2.0, 3.0, *q], atol=1e-15)
    np.testing.assert_allclose(st_.nu[:3], rotation_matrix(q).T @ v_n, atol=1e-15)
    np.testing.assert_allclose(st_.nu[3:], [0.01, 0.02, 0.03])
    assert (st_.frame_id, st_.child_frame_id) == ("ned", "base_link_frd")


def test_states_are_rate_limited_by_the_autopilot_clock() -> None:
    f = _fusion(state_rate_hz=50.0)
    f.on_local_position(LocalPosition(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), 0)
    out = [f.on_attitude(_att(t), 0) for t in range(0, 200, 10)]  # 100 Hz telemetry
    stamps = [s.stamp_ns // MS for s in out if s is not None]
    assert stamps == list(range(0, 200, 20))


def test_an_autopilot_reboot_keeps_stamps_increasing_and_reordering_is_dropped() -> None:
    f = _fusion()
    f.on_local_position(LocalPosition(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), 0)
    a = f.on_attitude(_att(50_000), 0)
    with pytest.raises(TelemetryError) as err:
        f.on_attitude(_att(49_990), 0)  # 10 ms back: a reordered datagram
    assert err.value.reason == "telemetry_out_of_order"
    b = f.on_attitude(_att(100), 0)  # 50 s back: rebooted; continues at 50 001 ms
    c = f.on_attitude(_att(120), 0)
    d = f.on_attitude(_att(140), 0)
    assert a is not None and b is None and c is not None and d is not None  # b: rate limit
    assert (a.stamp_ns, c.stamp_ns, d.stamp_ns) == (50_000 * MS, 50_021 * MS, 50_041 * MS)
    assert f.reboots == 1


@pytest.mark.parametrize(
    ("att", "reason"),
    [
        (_att(0, (1.0, 0.0, 0.0, 0.1)), "bad_quaternion"),
        (_att(0, (math.nan, 0.0, 0.0, 0.0)), "non_finite_telemetry"),
        (_att(0, w=(0.0, math.inf, 0.0)), "non_finite_telemetry"),
    ],
)
def test_bad_attitude_is_rejected_with_a_reason(att: Attitude, reason: str) -> None:
    with pytest.raises(TelemetryError) as err:
        _fusion().on_attitude(att, 0)
    assert err.value.reason == reason


def test_odometry_wins_while_fresh_then_local_position_takes_over() -> None:
    f = _fusion(position_source=PositionSource.AUTO, odometry_timeout=1.0)
    q = quat_from_euler(0.0, 0.0, math.pi / 2)  # heading east
    f.on_local_position(LocalPosition(0, (1.0, 1.0, 1.0), (0.0, 1.0, 0.0)), 0)
    f.on_odometry(OdometryFix(0, (5.0, 6.0, 7.0), (0.5, 0.0, 0.0), v_in_body=True), 0)
    s1 = f.on_attitude(_att(100, q), 500 * MS)
    assert s1 is not None
    np.testing.assert_allclose(s1.eta[:3], [5.0, 6.0, 7.0])
    np.testing.assert_allclose(s1.nu[:3], [0.5, 0.0, 0.0])  # body frame as given
    f.on_local_position(LocalPosition(1500, (1.0, 1.0, 1.0), (0.0, 1.0, 0.0)), 1500 * MS)
    s2 = f.on_attitude(_att(1600, q), 1600 * MS)  # ODOMETRY 1.6 s old: stale
    assert s2 is not None
    np.testing.assert_allclose(s2.eta[:3], [1.0, 1.0, 1.0])
    np.testing.assert_allclose(s2.nu[:3], [1.0, 0.0, 0.0], atol=1e-15)  # NED east = body forward
    only_lp = _fusion(position_source=PositionSource.LOCAL_POSITION_NED)
    only_lp.on_odometry(OdometryFix(0, (5.0, 6.0, 7.0), (0.5, 0.0, 0.0), True), 0)
    assert only_lp.on_attitude(_att(100), 0) is None


def test_odometry_frames_other_than_ned_and_frd_are_refused() -> None:
    mav = mavutil_v2().mavlink
    args = dict(time_usec=0, x=0, y=0, z=0, q=[1, 0, 0, 0], vx=0, vy=0, vz=0, rollspeed=0,
                pitchspeed=0, yawspeed=0, pose_covariance=[0.0] * 21,
                velocity_covariance=[0.0] * 21)  # fmt: skip
    ok = odometry_of(mav.MAVLink_odometry_message(frame_id=1, child_frame_id=12, **args))
    assert ok.v_in_body
    with pytest.raises(TelemetryError, match="frame_id: expected MAV_FRAME_LOCAL_NED"):
        odometry_of(mav.MAVLink_odometry_message(frame_id=20, child_frame_id=12, **args))
    with pytest.raises(TelemetryError, match="child_frame_id"):
        odometry_of(mav.MAVLink_odometry_message(frame_id=1, child_frame_id=8, **args))


# --- the core -------------------------------------------------------------------------------------

HB = VehicleHeartbeat(system=1, component=1, mav_type=12, autopilot=3, base_mode=129,
                      custom_mode=19, system_status=4)  # fmt: skip


def _core(cfg: BridgeConfig, pilot: PilotMapper, *, dry_run: bool = False) -> BridgeCore:
    return BridgeCore(mapper=pilot, output=cfg.output, heartbeat_timeout=3.0, flight_mode=19,
                      dry_run=dry_run)  # fmt: skip


def _run(core: BridgeCore, t: int, t_end: int) -> list[tuple[int, Any]]:
    """Tick ``core`` at each of its deadlines from ``t`` up to ``t_end`` (ns): (time, step)."""
    out = []
    while (t := core.deadline(t)) <= t_end:
        out.append((t, core.tick(t)))
    return out


def _serving(cfg: BridgeConfig, pilot: PilotMapper, **kw: Any) -> BridgeCore:
    core = _core(cfg, pilot, **kw)
    core.on_heartbeat(HB, 0)
    core.set_ready(0)
    core.on_controller(True, 0)
    return core


def test_start_up_sequence(cfg: BridgeConfig, pilot: PilotMapper) -> None:
    core = _core(cfg, pilot)
    assert (core.output, core.reason) == (OutputState.STOPPED, Reason.NO_LINK)
    assert core.tick(0).send == ()  # nothing to a vehicle not heard yet
    s = core.on_heartbeat(HB, 10 * MS)
    assert (core.link, core.output, core.reason) == (LinkState.UP, OutputState.NEUTRAL,
                                                     Reason.STARTING)  # fmt: skip
    assert s.send == pilot.neutral().messages and s.status_changed
    assert s.publish is not None and s.publish.force.tolist() == [0.0] * 8
    assert not core.publishing_states
    core.set_ready(12 * MS)
    assert (core.reason, core.publishing_states) == (Reason.NO_CONTROLLER, True)
    core.on_controller(True, 13 * MS)
    assert core.reason is Reason.NO_WRENCH
    cmd = pilot.command(np.array([10.0, 0, 0, 0, 0, 0]))
    s = core.on_wrench(7, cmd, 14 * MS)
    assert core.output is OutputState.ACTIVE
    assert s.send == cmd.messages and s.status_changed
    assert isinstance(s.publish, ThrusterCommand)
    assert (s.publish.stamp_ns, s.publish.dry_run) == (7, False)
    assert s.publish.tau_requested.tolist() == [10.0, 0, 0, 0, 0, 0]
    assert core.commands_sent == 2  # neutral when the link came up, then this one


def test_the_stream_keeps_its_rate_with_or_without_wrenches(
    cfg: BridgeConfig, pilot: PilotMapper
) -> None:
    core = _serving(cfg, pilot)
    steps = _run(core, 0, 1000 * MS)  # 1 s without a wrench
    assert [t // MS for t, s in steps if s.send] == list(range(20, 1001, 20))
    assert all(s.send == pilot.neutral().messages for _, s in steps if s.send)
    # 50 Hz of neutral: the pilot-input failsafe stays quiet
    cmd = pilot.command(np.array([0.0, 0, 5.0, 0, 0, 0]))
    assert core.on_wrench(1, cmd, 1000 * MS).send == cmd.messages
    assert core.tick(1020 * MS).send == ()  # the next wrench is due now: not yet re-sent
    assert core.deadline(1020 * MS) == 1030 * MS
    s = core.tick(1030 * MS)
    assert s.send == cmd.messages and s.publish is None  # half a period late: re-sent, not
    assert core.tick(1040 * MS).send == ()  # re-recorded; then at the stream's rate again
    assert core.tick(1050 * MS).send == cmd.messages


def test_wrench_timeout_gives_neutral_at_once(cfg: BridgeConfig, pilot: PilotMapper) -> None:
    core = _serving(cfg, pilot)
    cmd = pilot.command(np.array([15.0, 0, 0, 0, 0, 0]))
    core.on_wrench(1, cmd, 100 * MS)
    resent = [(t, s) for t, s in _run(core, 100 * MS, 340 * MS) if s.send]
    # re-sent at 50 Hz from half a period after the next wrench was due
    assert [t // MS for t, s in resent] == list(range(130, 341, 20))
    assert all(s.send == cmd.messages for _, s in resent)
    assert core.deadline(345 * MS) == 350 * MS and core.tick(350 * MS).send == cmd.messages
    assert core.deadline(350 * MS) == 350 * MS + 1  # then the timeout, to the ns
    s = core.tick(350 * MS + 1)
    assert (core.output, core.reason) == (OutputState.NEUTRAL, Reason.WRENCH_TIMEOUT)
    assert s.send == pilot.neutral().messages and s.status_changed
    assert s.publish is not None and s.publish.pwm.tolist() == [1500.0] * 8
    s = core.on_wrench(2, cmd, 400 * MS)  # the controller is back
    assert core.output is OutputState.ACTIVE and s.send == cmd.messages


def test_controller_gone_gives_neutral_at_once_and_drops_its_wrench(
    cfg: BridgeConfig, pilot: PilotMapper
) -> None:
    core = _serving(cfg, pilot)
    cmd = pilot.command(np.array([15.0, 0, 0, 0, 0, 0]))
    core.on_wrench(1, cmd, 100 * MS)
    s = core.on_controller(False, 105 * MS)
    assert (core.output, core.reason) == (OutputState.NEUTRAL, Reason.CONTROLLER_GONE)
    assert s.send == pilot.neutral().messages and s.publish is not None
    s = core.on_wrench(2, cmd, 106 * MS)  # a straggler from the dead controller
    assert s.send == () and core.rejects.count("no_controller_token") == 1
    core.on_controller(True, 110 * MS)
    assert core.reason is Reason.NO_WRENCH  # the old wrench does not come back


def test_lost_heartbeat_stops_sending_until_the_link_is_back(
    cfg: BridgeConfig, pilot: PilotMapper
) -> None:
    core = _serving(cfg, pilot)
    cmd = pilot.command(np.array([15.0, 0, 0, 0, 0, 0]))
    core.on_wrench(1, cmd, 0)
    steps = _run(core, 0, 3000 * MS)  # re-sent, then neutral after the wrench timeout
    assert sum(bool(s.send) for _, s in steps) == 150
    assert core.deadline(3000 * MS) == 3000 * MS + 1  # the heartbeat timeout, to the ns
    s = core.tick(3000 * MS + 1)
    assert (core.link, core.output, core.reason) == (LinkState.LOST, OutputState.STOPPED,
                                                     Reason.LINK_LOST)  # fmt: skip
    assert s.send == () and s.status_changed and core.link_losses == 1
    assert core.tick(3100 * MS).send == () and core.on_wrench(2, cmd, 3100 * MS).send == ()
    assert not core.publishing_states
    s = core.on_heartbeat(HB, 5000 * MS)
    assert core.link is LinkState.UP
    assert (core.output, core.reason) == (OutputState.NEUTRAL, Reason.WRENCH_TIMEOUT)
    assert s.send == pilot.neutral().messages


def test_dry_run_decides_and_records_but_sends_nothing(cfg: BridgeConfig,
                                                       pilot: PilotMapper) -> None:  # fmt: skip
    core = _serving(cfg, pilot, dry_run=True)
    cmd = pilot.command(np.array([15.0, 0, 0, 0, 0, 0]))
    s = core.on_wrench(3, cmd, 10 * MS)
    assert s.send == () and s.publish is not None and s.publish.dry_run
    assert core.tick(40 * MS).send == ()
    assert core.commands_sent == 0 and core.output is OutputState.ACTIVE
    assert core.status(50 * MS).dry_run


def test_shutdown_sends_neutral_once_then_nothing(cfg: BridgeConfig, pilot: PilotMapper) -> None:
    core = _serving(cfg, pilot)
    core.on_wrench(1, pilot.command(np.array([15.0, 0, 0, 0, 0, 0])), 0)
    s = core.shutdown(5 * MS)
    assert s.send == pilot.neutral().messages and s.publish is not None
    assert (core.output, core.reason) == (OutputState.STOPPED, Reason.SHUTDOWN)
    assert core.tick(100 * MS).send == ()
    assert not core.publishing_states


def test_leaving_the_flight_mode_gives_neutral_until_it_is_back(
    cfg: BridgeConfig, pilot: PilotMapper
) -> None:
    core = BridgeCore(mapper=pilot, output=cfg.output, heartbeat_timeout=3.0, flight_mode=19,
                      dry_run=False, require_mode=True)  # fmt: skip
    core.on_heartbeat(HB, 0)
    core.set_ready(0)
    core.on_controller(True, 0)
    cmd = pilot.command(np.array([15.0, 0, 0, 0, 0, 0]))
    assert core.on_wrench(1, cmd, 1 * MS).send == cmd.messages
    s = core.on_heartbeat(dataclasses.replace(HB, custom_mode=0), 2 * MS)  # someone: STABILIZE
    assert (core.output, core.reason) == (OutputState.NEUTRAL, Reason.WRONG_MODE)
    assert s.send == pilot.neutral().messages and not core.status(2 * MS).mode_ok
    assert core.on_wrench(2, cmd, 3 * MS).send == ()
    core.on_heartbeat(HB, 4 * MS)
    assert core.on_wrench(3, cmd, 5 * MS).send == cmd.messages


def test_a_wrench_older_than_the_last_is_dropped(cfg: BridgeConfig, pilot: PilotMapper) -> None:
    core = _serving(cfg, pilot)
    a = pilot.command(np.array([15.0, 0, 0, 0, 0, 0]))
    b = pilot.command(np.array([-15.0, 0, 0, 0, 0, 0]))
    core.on_wrench(20, a, 0)
    assert core.on_wrench(10, b, 1 * MS).send == ()
    assert core.rejects.count("stale_wrench") == 1
    assert core.on_wrench(20, b, 2 * MS).send == b.messages  # the same stamp again is fine


def test_a_wrench_for_an_old_state_is_dropped(cfg: BridgeConfig, pilot: PilotMapper) -> None:
    """Wrenches that waited (a stopped bridge, a full buffer) must not drive the vehicle."""
    core = _serving(cfg, pilot)
    cmd = pilot.command(np.array([15.0, 0, 0, 0, 0, 0]))
    core.note_state(1000 * MS, 0)  # stamps: the autopilot's clock; times: ours
    assert core.on_wrench(1000 * MS, cmd, 3 * MS).send == cmd.messages  # answers the newest
    core.note_state(2000 * MS, 1000 * MS)
    # 1 s behind the newest state (more than the 0.25 s wrench timeout): dropped
    assert core.on_wrench(1020 * MS, cmd, 1001 * MS).send == ()
    assert core.on_wrench(1760 * MS, cmd, 1002 * MS).send == cmd.messages  # 0.24 s behind: kept
    # no state went out for longer than the timeout (this process was stopped): a wrench for
    # the last one (or an older) is for an old state, whatever its own stamp says
    assert core.on_wrench(2000 * MS, cmd, 1251 * MS).send == ()
    assert core.rejects.count("wrench_for_old_state") == 2
    core.note_state(2300 * MS, 1300 * MS)
    assert core.on_wrench(2300 * MS, cmd, 1302 * MS).send == cmd.messages
    assert core.rejects.count("stale_wrench") == 0


def test_the_link_drops_what_queued_while_the_process_stalled(cfg: BridgeConfig) -> None:
    from ardusub_sim.vehicle import free_udp_port
    from bridge.link import STALL_S, MavlinkLink
    from interfaces.clock import ManualClock

    port = free_udp_port()
    clock = ManualClock(10**12)
    link = MavlinkLink(dataclasses.replace(cfg.mavlink, connection=f"udpin:127.0.0.1:{port}"),
                       clock=clock)  # fmt: skip
    vehicle = mavutil_v2().mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1)
    try:
        def send(n: int) -> None:
            for k in range(n):
                vehicle.mav.statustext_send(6, f"m{k}".encode())

        def take(expect: int) -> list[Any]:
            got: list[Any] = []
            for _ in range(50):  # datagrams on loopback: in a few receives at most
                got += link.receive(0.02)
                if len(got) >= expect:
                    break
            return got

        send(3)
        assert [m.text for m in take(3)] == ["m0", "m1", "m2"]
        send(5)  # on loopback, queued in the link's socket by the time sendto returns
        clock.advance(int((STALL_S + 0.1) * 1e9))  # the receive thread did not run meanwhile
        assert link.receive(0.02) == []
        assert (link.stalls, link.dropped_after_stall) == (1, 5)
        send(2)
        assert [m.text for m in take(2)] == ["m0", "m1"]  # afterwards, as before
        assert link.stalls == 1
    finally:
        vehicle.close()
        link.close()


def test_status_reports_link_vehicle_and_counters(cfg: BridgeConfig, pilot: PilotMapper) -> None:
    core = _serving(cfg, pilot)
    core.on_wrench(1, pilot.command(np.array([1.0, 0, 0, 0, 0, 0])), 10 * MS)
    core.rejects.add("truncated")
    core.note_state(123, 200 * MS)
    st_ = core.status(260 * MS)
    assert (st_.link, st_.output, st_.reason) == ("up", "active", "")
    assert (st_.vehicle_system, st_.armed, st_.custom_mode, st_.mode_ok) == (1, True, 19, True)
    assert (st_.heartbeat_age, st_.wrench_age) == (0.26, 0.25)
    assert (st_.states_published, st_.rejected_total, st_.reject_reasons) == (1, 1, ("truncated",))
    assert BridgeStatus.from_bytes(st_.to_bytes()) == st_


# --- the shell: Zenoh in process, a fake MAVLink link ---------------------------------------------


class FakeLink:
    """A vehicle that answers heartbeats and commands; records what the bridge sends."""

    def __init__(self) -> None:
        self.mav = mavutil_v2().mavlink
        self._encoder = self.mav.MAVLink(None, srcSystem=1, srcComponent=1)
        self._parser = self.mav.MAVLink(None)
        self.inbox: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self.actuators: list[tuple[Any, ...]] = []
        self.commands: list[int] = []
        self.sent = threading.Event()
        self.custom_mode = 19
        self.base_mode = 1
        self.params = fw.default_params(fw.Generation.V4_6) | {"JS_GAIN_DEFAULT": 1.0}

    def vehicle_message(self, msg: Any) -> Any:
        """``msg`` as it arrives from system 1, component 1 (packed and parsed)."""
        m = self._parser.parse_char(msg.pack(self._encoder))
        assert m is not None
        return m

    def heartbeat(self) -> None:
        self.inbox.put(self.vehicle_message(self.mav.MAVLink_heartbeat_message(
            12, 3, self.base_mode, self.custom_mode, 4, 3)))
        self.inbox.put(self.vehicle_message(self.mav.MAVLink_local_position_ned_message(
            0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)))

    def receive(self, timeout: float) -> list[Any]:
        try:
            out = [self.inbox.get(timeout=timeout)]
        except queue.Empty:
            return []
        while not self.inbox.empty():
            out.append(self.inbox.get())
        return out

    def send_heartbeat(self) -> None:
        self.heartbeat()  # every GCS heartbeat is answered: the link stays up

    def send_actuators(self, target: tuple[int, int], messages: Any) -> None:
        self.actuators.append(tuple(messages))
        self.sent.set()

    def send_command(self, target: tuple[int, int], command: int, params: Any,
                     confirmation: int) -> None:  # fmt: skip
        self.commands.append(command)
        self.inbox.put(self.vehicle_message(self.mav.MAVLink_command_ack_message(
            command, 0, 0, 0, 255, 190)))
        if command == 512:  # REQUEST_MESSAGE AUTOPILOT_VERSION
            self.inbox.put(self.vehicle_message(self.mav.MAVLink_autopilot_version_message(
                0, fw.flight_sw_version(fw.Generation.V4_6), 0, 0, 0, b"\0" * 8, b"\0" * 8,
                b"\0" * 8, 0, 0, 0)))

    def send_param_request(self, target: tuple[int, int], name: str) -> None:
        if name in self.params:
            self.inbox.put(self.vehicle_message(self.mav.MAVLink_param_value_message(
                name.encode(), self.params[name], 9, len(self.params), 0)))

    def close(self) -> None:
        pass


@pytest.fixture
def zenoh_pair() -> Iterator[tuple[Any, Any, Keys]]:
    import zenoh

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    keys = Keys(f"test/t{uuid.uuid4().hex[:10]}")
    with zenoh.open(zenoh_config(SessionSettings(listen=(ep,)))) as a, \
            zenoh.open(zenoh_config(SessionSettings(connect=(ep,)))) as b:  # fmt: skip
        yield a, b, keys


def _until(q: queue.SimpleQueue[Any], pred: Any, timeout: float = 10.0) -> Any:
    """The first item of ``q`` satisfying ``pred``; queue.Empty after ``deadline(timeout)`` s in
    all."""
    end = time.monotonic() + deadline(timeout)
    while True:
        item = q.get(timeout=max(end - time.monotonic(), 0.001))
        if pred(item):
            return item


def test_service_rejects_bad_wrenches_counts_them_and_keeps_serving(
    cfg: BridgeConfig, zenoh_pair: tuple[Any, Any, Keys]
) -> None:
    ses_bridge, ses_test, keys = zenoh_pair
    link = FakeLink()
    bridge_cfg = dataclasses.replace(cfg, keys=keys, status_rate_hz=20.0)
    svc = BridgeService(bridge_cfg, ses_bridge, link=link)
    records: queue.SimpleQueue[ThrusterCommand] = queue.SimpleQueue()
    statuses: queue.SimpleQueue[BridgeStatus] = queue.SimpleQueue()
    subs = [ses_test.declare_subscriber(keys.thrusters, lambda s: records.put(
                ThrusterCommand.from_bytes(bytes(s.payload)))),
            ses_test.declare_subscriber(status_key(keys), lambda s: statuses.put(
                BridgeStatus.from_bytes(bytes(s.payload))))]  # fmt: skip
    token = ses_test.liveliness().declare_token(keys.alive(Role.CONTROLLER))
    stop = threading.Event()
    result: list[int] = []
    runner = threading.Thread(target=lambda: result.append(svc.run(stop)))
    link.heartbeat()
    runner.start()
    try:
        _until(statuses, lambda st_: st_.reason == "no_wrench")  # ready, controller seen
        assert link.commands == [512, 511, 511, 511]  # version, message intervals; no --arm
        good = Wrench(stamp_ns=5, tau=[12.0, 0, 0, 0, 0, 0]).to_bytes()
        bad_string = good.replace(b"base_link_frd", b"base_link_fr\xff")
        for n, bad in enumerate((b"\x00\x01\x00\x00", good[:-3], bad_string), start=1):
            ses_test.put(keys.wrench, bad)  # one at a time: the newest wrench wins
            _until(statuses, lambda st_, n=n: st_.rejected_total == n)
        ses_test.put(keys.wrench, good)
        rec = _until(records, lambda r: r.stamp_ns == 5)
        assert rec.tau_requested.tolist() == [12.0, 0, 0, 0, 0, 0] and not rec.dry_run
        expected = svc.mapper.command(np.array([12.0, 0, 0, 0, 0, 0]))
        assert expected.messages in link.actuators
        (mc,) = expected.messages  # 4.6: pitch and roll in MANUAL_CONTROL s, t
        assert isinstance(mc, ManualControlOut) and mc.extensions == 3
        st_ = _until(statuses, lambda st_: st_.output == "active")
        assert dict(zip(st_.reject_reasons, st_.reject_counts, strict=True)) == {
            "bad_string": 1, "truncated": 2}
        assert runner.is_alive()
    finally:
        stop.set()
        runner.join(10)
        token.undeclare()
        for s in subs:
            s.undeclare()
    assert result == [0]
    assert link.actuators[-1] == svc.mapper.neutral().messages
    assert svc.preflight is not None and svc.preflight.ok
