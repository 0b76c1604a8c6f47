"""bridge.pilot_inverse: pilot inputs for wanted thrusts, and the null-space shift."""

from __future__ import annotations

import itertools

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from bridge.ardusub import (
    HORIZONTAL,
    VECTORED_6DOF_FACTORS,
    VERTICAL,
    Mixer,
    mix,
    motor_forces,
)
from bridge.pilot_inverse import pilot_inputs_for_thrusts, realizable_forces
from physics.allocation import Allocator, allocate
from physics.t200 import T200Curve, t200_curve
from physics.vehicle import VehicleParams


def wrench(
    u: npt.ArrayLike, mixer: Mixer, curve: T200Curve, B: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """Body wrench (6,) of pilot inputs through mixer, T200 curve and configuration matrix."""
    return B @ motor_forces(mix(u, mixer), curve, mixer)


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
