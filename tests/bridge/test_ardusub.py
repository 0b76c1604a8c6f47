"""bridge.ardusub: the VECTORED_6DOF mixer, its sign conventions, the inverse, pilot encodings."""

from __future__ import annotations

import itertools
import math

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from bridge.ardusub import (
    FORWARD,
    HORIZONTAL,
    INPUT_AXES,
    LATERAL,
    PITCH,
    ROLL,
    THROTTLE,
    VECTORED_6DOF_FACTORS,
    VERTICAL,
    YAW,
    Mixer,
    ardusub_sense,
    mix,
    motor_forces,
    motor_pwm,
)
from bridge.joystick import (
    ManualControl,
    inputs_from_manual_control,
    inputs_from_rc_override,
    manual_control_from_inputs,
    rc_override_from_inputs,
)
from bridge.pilot_inverse import pilot_inputs_for_thrusts, realizable_forces
from interfaces.allocation import Allocator, allocate
from interfaces.errors import ConfigError
from interfaces.t200 import KGF, T200Curve, t200_curve
from interfaces.vehicle import Thruster, VehicleParams

F_MAX = 5.245 * KGF  # T200 forward at 16 V, N
F_REV = 4.069 * KGF  # T200 reverse at 16 V, N
H = 1.0 / math.sqrt(2.0)


def unit(axis: int, value: float = 1.0) -> npt.NDArray[np.float64]:
    u = np.zeros(6)
    u[axis] = value
    return u


def wrench(
    u: npt.ArrayLike, mixer: Mixer, curve: T200Curve, B: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """Body wrench (6,) of pilot inputs through mixer, T200 curve and configuration matrix."""
    return B @ motor_forces(mix(u, mixer), curve, mixer)


# --- forward model ----------------------------------------------------------------------------


def test_factors_are_ardusubs_vectored_6dof() -> None:
    assert INPUT_AXES == ("roll", "pitch", "yaw", "throttle", "forward", "lateral")
    np.testing.assert_array_equal(VECTORED_6DOF_FACTORS[0], [0, 0, 1, 0, -1, 1])
    np.testing.assert_array_equal(VECTORED_6DOF_FACTORS[4], [1, -1, 0, -1, 0, 0])
    np.testing.assert_array_equal(VECTORED_6DOF_FACTORS[7], [-1, 1, 0, -1, 0, 0])
    assert not VECTORED_6DOF_FACTORS.flags.writeable


def test_pure_forward_drives_the_horizontal_motors_to_their_ends(mixer: Mixer) -> None:
    out = mix(unit(FORWARD), mixer)
    np.testing.assert_array_equal(out, [-1, -1, 1, 1, 0, 0, 0, 0])
    np.testing.assert_array_equal(motor_pwm(out), [1100, 1100, 1900, 1900, 1500, 1500, 1500, 1500])


def test_each_group_is_normalised_on_its_own(mixer: Mixer) -> None:
    u = np.zeros(6)
    u[[YAW, FORWARD, LATERAL]] = 1.0  # horizontal: (1, -3, 1, 1) / 3
    u[[ROLL, THROTTLE]] = [1.0, 0.25]  # vertical: (0.75, -1.25, 0.75, -1.25) / 1.25
    out = mix(u, mixer)
    np.testing.assert_allclose(out[:4], np.array([1, -3, 1, 1]) / 3, rtol=0, atol=1e-15)
    np.testing.assert_allclose(out[4:], np.array([0.75, -1.25, 0.75, -1.25]) / 1.25, rtol=0,
                               atol=1e-15)  # fmt: skip
    small = mix(0.3 * unit(PITCH), mixer)  # no normalisation below 1
    np.testing.assert_allclose(small, [0, 0, 0, 0, -0.3, -0.3, 0.3, 0.3], rtol=0, atol=1e-15)


def test_motor_pwm_is_1500_plus_400_out_and_ardusub_truncates() -> None:
    np.testing.assert_allclose(motor_pwm([0.3337, -0.3337, 1.2]), [1633.48, 1366.52, 1900.0])
    np.testing.assert_array_equal(motor_pwm([0.3337, -0.3337], quantize=True), [1633.0, 1366.0])


def test_inputs_outside_their_range_are_rejected(mixer: Mixer) -> None:
    with pytest.raises(ValueError, match=r"inputs: expected six values in \[-1, 1\]"):
        mix(unit(FORWARD, 1.5), mixer)
    with pytest.raises(ValueError, match=r"inputs: expected shape \(6,\)"):
        mix(np.zeros(4), mixer)


# --- sign conventions -------------------------------------------------------------------------


def test_sense_from_the_heavys_geometry_is_minus_one_on_every_motor(heavy: VehicleParams) -> None:
    # ArduPilot SITL (SIM_Submarine.h): a positive output pushes along (F, L, -T) and turns
    # about (R, P, Y). Against the vehicle file's e_i that is the opposite on all eight motors:
    # motors 1-4 (as design.md says) and the vertical 5-8 too (T = -1, e = up: it pushes down).
    sense = ardusub_sense(VECTORED_6DOF_FACTORS, heavy.B_config)
    np.testing.assert_array_equal(sense, -np.ones(8))
    np.testing.assert_array_equal(Mixer().sense, sense)


def test_sense_follows_a_flipped_thruster(heavy: VehicleParams) -> None:
    flipped = list(heavy.thrusters)
    t5 = flipped[4]
    flipped[4] = Thruster(position=t5.position, direction=-t5.direction, f_min=t5.f_min,
                          f_max=t5.f_max)  # fmt: skip
    B = np.array([np.concatenate([t.direction, np.cross(t.position, t.direction)])
                  for t in flipped]).T  # fmt: skip
    np.testing.assert_array_equal(ardusub_sense(VECTORED_6DOF_FACTORS, B),
                                  [-1, -1, -1, -1, 1, -1, -1, -1])  # fmt: skip


def test_motors_in_the_wrong_order_are_rejected(heavy: VehicleParams) -> None:
    B = heavy.B_config[:, [1, 0, 2, 3, 4, 5, 6, 7]]
    with pytest.raises(ConfigError, match="motor 1: its ArduSub factors expect"):
        ardusub_sense(VECTORED_6DOF_FACTORS, B)


@pytest.mark.parametrize("value", [1.0, -1.0, 0.5])
def test_each_pilot_input_gives_its_intuitive_wrench(
    value: float, mixer: Mixer, curve: T200Curve, heavy: VehicleParams
) -> None:
    """forward +X, lateral +Y, throttle up -Z, roll +K, pitch +M, yaw +N (ArduSub/FRD).

    The rest is physics the numbers show: the horizontal thrusters sit 8.5 cm below the CO
    (surge pitches the nose up, sway rolls to port), and the T200 pushes harder forward than in
    reverse, so roll and pitch (one side forward, the other reverse) also push down 23 N.
    """
    B = heavy.B_config
    s = 1.0 if value > 0 else -1.0
    t_fwd = float(curve.pwm_to_force(1500 + 400 * abs(value)))  # T200 forward thrust, N
    t_rev = -float(curve.pwm_to_force(1500 - 400 * abs(value)))  # T200 reverse thrust, N
    both = t_fwd + t_rev

    tau = wrench(unit(FORWARD, value), mixer, curve, B)
    x = 2 * H * both * s
    np.testing.assert_allclose(tau, [x, 0, 0, 0, 0.085 * x, 0], rtol=0, atol=1e-9)

    tau = wrench(unit(LATERAL, value), mixer, curve, B)
    y = 2 * H * both * s
    np.testing.assert_allclose(tau, [0, y, 0, -0.085 * y, 0, 0], rtol=0, atol=1e-9)

    tau = wrench(unit(YAW, value), mixer, curve, B)
    n = 2 * (0.156 + 0.111) * H * both * s
    np.testing.assert_allclose(tau, [0, 0, 0, 0, 0, n], rtol=0, atol=1e-9)

    tau = wrench(unit(THROTTLE, value), mixer, curve, B)
    heave = -4 * (t_rev if s > 0 else t_fwd) * s  # up: every vertical motor in reverse
    np.testing.assert_allclose(tau, [0, 0, heave, 0, 0, 0], rtol=0, atol=1e-9)

    tau = wrench(unit(ROLL, value), mixer, curve, B)
    np.testing.assert_allclose(tau, [0, 0, 2 * (t_fwd - t_rev), 2 * 0.218 * both * s, 0, 0],
                               rtol=0, atol=1e-9)  # fmt: skip

    tau = wrench(unit(PITCH, value), mixer, curve, B)
    np.testing.assert_allclose(tau, [0, 0, 2 * (t_fwd - t_rev), 0, 2 * 0.12 * both * s, 0],
                               rtol=0, atol=1e-9)  # fmt: skip


def test_full_inputs_reach_the_vehicles_wrench_limits(
    mixer: Mixer, curve: T200Curve, heavy: VehicleParams
) -> None:
    B = heavy.B_config
    assert wrench(unit(FORWARD), mixer, curve, B)[0] == pytest.approx(heavy.tau_max[0], rel=1e-9)
    assert wrench(unit(YAW), mixer, curve, B)[5] == pytest.approx(heavy.tau_max[5], rel=1e-9)
    assert wrench(unit(THROTTLE), mixer, curve, B)[2] == pytest.approx(-4 * F_REV, rel=1e-9)
    assert wrench(unit(THROTTLE, -1), mixer, curve, B)[2] == pytest.approx(4 * F_MAX, rel=1e-9)


def test_force_limits_through_ardusub(mixer: Mixer, curve: T200Curve) -> None:
    lo, hi = mixer.force_limits(curve)
    np.testing.assert_allclose(lo, [-F_MAX] * 8, rtol=1e-12)
    np.testing.assert_allclose(hi, [F_REV] * 8, rtol=1e-12)
    lo1, hi1 = Mixer(sense=np.ones(8)).force_limits(curve)
    np.testing.assert_allclose(lo1, [-F_REV] * 8, rtol=1e-12)
    np.testing.assert_allclose(hi1, [F_MAX] * 8, rtol=1e-12)


# --- the inverse ------------------------------------------------------------------------------


def reachable_inputs(draw: st.DrawFn) -> npt.NDArray[np.float64]:
    """Pilot inputs whose mix needs no normalisation, some motors in the dead band."""
    u = np.zeros(6)
    for group in (VERTICAL, HORIZONTAL):
        F = VECTORED_6DOF_FACTORS[:, list(group)]
        F = F[np.abs(F).sum(axis=1) > 0]
        v = np.array(draw(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3)))
        v *= 1.0 / max(1.0, float(np.abs(F @ v).max()))
        u[list(group)] = v
    return u


@settings(max_examples=60, deadline=None)
@given(data=st.data(), voltage=st.sampled_from([12.0, 14.8, 16.0]))
def test_reachable_thrusts_are_reproduced(
    data: st.DataObject, voltage: float, mixer: Mixer
) -> None:
    curve = t200_curve(voltage)
    u_true = data.draw(st.composite(lambda d: reachable_inputs(d))())
    if data.draw(st.booleans()):  # put some motors in (or at the edge of) the dead band
        u_true = u_true * 0.02
    f = motor_forces(mix(u_true, mixer), curve, mixer)
    sol = pilot_inputs_for_thrusts(f, curve, mixer=mixer)
    np.testing.assert_allclose(sol.forces, f, rtol=0, atol=1e-9)
    assert sol.residual_norm < 1e-9
    assert (np.abs(sol.inputs) <= 1.0).all()
    np.testing.assert_array_equal(sol.outputs, mix(sol.inputs, mixer))
    np.testing.assert_allclose(sol.pwm, 1500 + 400 * sol.outputs, rtol=0, atol=1e-9)


def test_zero_thrust_gives_neutral_inputs(curve: T200Curve, mixer: Mixer) -> None:
    sol = pilot_inputs_for_thrusts(np.zeros(8), curve, mixer=mixer)
    np.testing.assert_array_equal(sol.forces, np.zeros(8))
    np.testing.assert_allclose(sol.inputs, np.zeros(6), rtol=0, atol=1e-15)
    np.testing.assert_allclose(sol.pwm, np.full(8, 1500.0), rtol=0, atol=1e-12)
    # One vertical motor asked for 10 N, the others 0 N: those stay in the dead band.
    sol = pilot_inputs_for_thrusts([0, 0, 0, 0, 10.0, 0, 0, 0], curve, mixer=mixer)
    np.testing.assert_allclose(sol.pwm[:4], np.full(4, 1500.0), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(sol.forces[:4], np.zeros(4))


def brute_force(f: npt.NDArray[np.float64], curve: T200Curve, mixer: Mixer) -> float:
    """min ||forces(inputs) - f||^2 by a 41^3 grid per group, refined by Nelder-Mead."""
    g = np.linspace(-1.0, 1.0, 41)
    grid = np.array(list(itertools.product(g, g, g)))
    total = 0.0
    for group in (VERTICAL, HORIZONTAL):
        cols = list(group)
        motors = np.flatnonzero(np.abs(VECTORED_6DOF_FACTORS[:, cols]).sum(axis=1) > 0)
        F = VECTORED_6DOF_FACTORS[np.ix_(motors, cols)]

        def cost(U: npt.NDArray[np.float64], F=F, motors=motors) -> npt.NDArray[np.float64]:
            out = U @ F.T
            out = out / np.maximum(1.0, np.abs(out).max(axis=-1, keepdims=True))
            forces = mixer.sense[motors] * curve.pwm_to_force(1500 + 400 * out)
            return np.asarray(((forces - f[motors]) ** 2).sum(axis=-1))

        c = cost(grid)
        u0 = grid[int(np.argmin(c))]
        res = minimize(lambda u, cost=cost: float(cost(np.clip(u, -1, 1)[None, :])[0]), u0,
                       method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-12,
                                                      "maxiter": 4000})  # fmt: skip
        total += min(float(res.fun), float(c.min()))
    return total


@pytest.mark.parametrize("seed", range(8))
def test_unreachable_thrusts_leave_the_least_residual(
    seed: int, curve: T200Curve, mixer: Mixer
) -> None:
    rng = np.random.default_rng(seed)
    f = rng.uniform(-55.0, 55.0, 8)
    if seed % 2:
        f[rng.integers(0, 8, 3)] = 0.0
    sol = pilot_inputs_for_thrusts(f, curve, mixer=mixer)
    best = brute_force(f, curve, mixer)
    assert sol.residual_norm**2 <= best * (1 + 1e-9) + 1e-9
    assert sol.residual_norm**2 == pytest.approx(best, rel=1e-3)  # the search was not careless
    np.testing.assert_allclose(sol.residual, f - sol.forces, rtol=0, atol=0)


WRENCHES = [
    [40.0, -20.0, 30.0, 2.0, -1.0, 3.0],
    [0.0, 0.0, -80.0, 0.0, 0.0, 5.0],
    [100.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [129.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [5.0, 0.0, 0.0, 0.0, 0.0, 0.0],
]


@pytest.mark.parametrize("tau", WRENCHES)
def test_allocated_forces_need_the_null_space_shift(
    tau: list[float], ardusub_alloc: Allocator, heavy: VehicleParams, curve: T200Curve,
    mixer: Mixer,
) -> None:  # fmt: skip
    """allocate -> realizable_forces -> pilot inputs gives the wrench exactly."""
    r = allocate(tau, ardusub_alloc)
    assert np.abs(r.tau_error).max() < 1e-9
    f = realizable_forces(r.forces, curve, heavy.B_config, mixer=mixer)
    np.testing.assert_allclose(heavy.B_config @ f, heavy.B_config @ r.forces, rtol=0, atol=1e-12)
    sol = pilot_inputs_for_thrusts(f, curve, mixer=mixer)
    assert sol.residual_norm < 1e-9
    np.testing.assert_allclose(heavy.B_config @ sol.forces, tau, rtol=0, atol=1e-9)
    # Without the shift the T200's non-linearity leaves a real error (0.1-8 N here).
    raw = pilot_inputs_for_thrusts(r.forces, curve, mixer=mixer)
    if np.abs(tau).max() > 0:
        assert raw.residual_norm > 0.05


def test_shift_stops_at_the_motors_limits(
    ardusub_alloc: Allocator, heavy: VehicleParams, curve: T200Curve, mixer: Mixer
) -> None:
    r = allocate([300.0, 0.0, 0.0, 0.0, 0.0, 0.0], ardusub_alloc)  # all horizontal saturated
    f = realizable_forces(r.forces, curve, heavy.B_config, mixer=mixer)
    lo, hi = mixer.force_limits(curve)
    assert (f >= lo - 1e-12).all()
    assert (f <= hi + 1e-12).all()
    np.testing.assert_allclose(heavy.B_config @ f, r.tau_achieved, rtol=0, atol=1e-9)


def test_shift_refuses_a_geometry_it_would_disturb(heavy: VehicleParams, curve: T200Curve) -> None:
    B = np.array(heavy.B_config)
    B[:, 0] *= 1.5  # thruster 1 no longer cancels the others
    with pytest.raises(ValueError, match="would change the wrench"):
        realizable_forces(np.zeros(8), curve, B)


def test_inverse_mutates_nothing(curve: T200Curve, mixer: Mixer) -> None:
    f = np.array([10.0, -5.0, 3.0, 0.0, 20.0, -20.0, 1.0, 0.0])
    f0 = f.copy()
    a = pilot_inputs_for_thrusts(f, curve, mixer=mixer)
    b = pilot_inputs_for_thrusts(f, curve, mixer=mixer)
    np.testing.assert_array_equal(f, f0)
    np.testing.assert_array_equal(a.inputs, b.inputs)
    with pytest.raises(ValueError, match="read-only"):
        a.inputs[0] = 1.0
    with pytest.raises(ValueError, match=r"f_desired: expected shape \(8,\)"):
        pilot_inputs_for_thrusts(np.zeros(6), curve, mixer=mixer)


# --- pilot encodings --------------------------------------------------------------------------


def test_rc_override_channels_and_round_trip() -> None:
    u = np.zeros(6)
    u[[ROLL, PITCH, YAW, THROTTLE, FORWARD, LATERAL]] = [0.25, -0.5, 1.0, -1.0, 0.1, 0.0]
    ch = rc_override_from_inputs(u)
    assert ch == (1300, 1600, 1100, 1900, 1540, 1500)  # pitch, roll, throttle, yaw, fwd, lat
    np.testing.assert_allclose(inputs_from_rc_override(ch), u, rtol=0, atol=1e-15)
    assert rc_override_from_inputs(np.full(6, 0.0012)) == (1500,) * 6  # rounds to whole us


def test_manual_control_axes_and_round_trip() -> None:
    u = np.zeros(6)
    u[[FORWARD, LATERAL, THROTTLE, YAW]] = [0.5, -0.25, 0.5, 1.0]
    mc = manual_control_from_inputs(u)
    assert mc == ManualControl(x=500, y=-250, z=750, r=1000)
    np.testing.assert_allclose(inputs_from_manual_control(mc), u, rtol=0, atol=1e-15)
    assert manual_control_from_inputs(unit(THROTTLE, -1.0)).z == 0
    assert manual_control_from_inputs(np.zeros(6)) == ManualControl(0, 0, 500, 0)


def test_manual_control_undoes_the_joystick_gain() -> None:
    # ArduSub scales x by 0.4 gain (us per unit): at gain 0.5, x = 500 is forward 0.25.
    u = unit(FORWARD, 0.25)
    mc = manual_control_from_inputs(u, gain=0.5)
    assert mc.x == 500
    np.testing.assert_allclose(inputs_from_manual_control(mc, gain=0.5), u, rtol=0, atol=1e-15)
    assert manual_control_from_inputs(unit(FORWARD, 0.75), gain=0.5).x == 1000  # saturates


def test_manual_control_cannot_carry_roll_or_pitch() -> None:
    with pytest.raises(ValueError, match="MANUAL_CONTROL carries no roll or pitch"):
        manual_control_from_inputs(unit(ROLL, 0.1))
    with pytest.raises(ValueError, match="gain: expected 0 < gain <= 1"):
        manual_control_from_inputs(np.zeros(6), gain=0.0)


def test_mixer_rejects_bad_frames() -> None:
    with pytest.raises(ConfigError, match="sense: expected"):
        Mixer(sense=np.full(8, 0.5))
    mixed = np.array(VECTORED_6DOF_FACTORS)
    mixed[0, ROLL] = 1.0  # a horizontal motor in the vertical group too
    with pytest.raises(ConfigError, match="every motor in one group only"):
        Mixer(factors=mixed)
