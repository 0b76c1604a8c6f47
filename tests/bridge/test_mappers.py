"""bridge.mappers: the pilot and thrusters output mappers, and the last gate on every value."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.ardusub import Mixer, mix, motor_pwm
from bridge.config import BridgeConfig, PilotTransport, config_from_dict
from bridge.joystick import (
    inputs_from_rc_override,
    manual_control_from_inputs,
    rc_override_from_inputs,
)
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
from physics.allocation import allocate
from physics.t200 import t200_curve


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
            channels = [c if c != RC_IGNORE else channels[i] for i, c in enumerate(m.channels[:6])]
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
            abs(target[axis] - 1500) > 400 * gain - 1 and abs(got[axis] - target[axis]) <= 400
        )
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
    if u is None:
        # Not exact for the fast inverse: either the core's least squares has a residual too,
        # or (a motor asked for a force within rounding of the dead band's 0 N) the mapper's
        # bounded least squares, which it then takes, lands on the core's forces.
        near = pilot._inverse.nearest_inputs(f)
        got = mixer.sense * curve.pwm_to_force(motor_pwm(mix(near, mixer)))
        assert ref.residual_norm > 1e-9 or np.abs(got - ref.forces).max() <= 1e-6, (
            ref.residual_norm,
            got - ref.forces,
        )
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
