"""bridge.ardusub: the VECTORED_6DOF mixer forwards and its sign conventions."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest

from bridge.ardusub import (
    FORWARD,
    INPUT_AXES,
    LATERAL,
    PITCH,
    ROLL,
    THROTTLE,
    VECTORED_6DOF_FACTORS,
    YAW,
    Mixer,
    ardusub_sense,
    mix,
    motor_forces,
    motor_pwm,
)
from interfaces.errors import ConfigError
from physics.allocation import Allocator, allocate
from physics.t200 import KGF, T200Curve
from physics.vehicle import Thruster, VehicleParams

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
    # motors 1-4 (docs/design-notes.md) and the vertical 5-8 too (T = -1, e = up: it pushes down).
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


def test_ardusub_limits_move_the_heave_edge(ardusub_alloc: Allocator, alloc: Allocator) -> None:
    # Up (-Z) needs +f along e = up: 4 x 51.44 N with the file's limits, 4 x 39.90 N via ArduSub.
    up_file = allocate([0, 0, -250.0, 0, 0, 0], alloc).tau_achieved[2]
    up_ardusub = allocate([0, 0, -250.0, 0, 0, 0], ardusub_alloc).tau_achieved[2]
    assert up_file == pytest.approx(-4 * F_MAX, rel=1e-9)
    assert up_ardusub == pytest.approx(-4 * F_REV, rel=1e-9)
    down = allocate([0, 0, 250.0, 0, 0, 0], ardusub_alloc).tau_achieved[2]
    assert down == pytest.approx(4 * F_MAX, rel=1e-9)
