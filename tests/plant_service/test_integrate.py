"""plant_service.integrate: RK4 accuracy and the plant's physics over time, all with numbers."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg

from physics.quaternion import quat_from_euler, rotation_matrix
from physics.vehicle import VehicleParams
from plant_service.integrate import DEFAULT_STEP, MAX_STEP, integrate, rk4_step, step_count
from plant_service.model import NU, Q, derivative, kinetic_energy, plant_model, state_vector

ZERO3 = np.zeros(3)
ZERO6 = np.zeros(6)
TUMBLING_NU = np.array([0.4, -0.2, 0.3, 1.0, -0.7, 0.5])  # m/s, rad/s: every axis spinning


def _tilt(x: np.ndarray) -> float:
    """Angle between body z and NED down, rad: 2 asin |(eps1, eps2)| (exact near level)."""
    return 2.0 * math.asin(min(1.0, math.hypot(x[4], x[5])))


def _run(x: np.ndarray, tau: np.ndarray, p: VehicleParams, current: np.ndarray,
         chunks: int, chunk: float) -> list[np.ndarray]:  # fmt: skip
    """States after each of ``chunks`` calls of integrate(duration=chunk)."""
    out = []
    for _ in range(chunks):
        x = integrate(x, tau, p, current, chunk)
        out.append(x)
    return out


# --- the generic RK4 step --------------------------------------------------------------------


def test_rk4_step_local_error_on_a_linear_system() -> None:
    # x_dot = A x + b u: one step against the exact solution; RK4's local error is O(h^5).
    A = np.array([[0.0, 1.0], [-4.0, -0.4]])
    b = np.array([0.0, 1.0])
    x0, u = np.array([1.0, 0.0]), np.array([2.0])

    def f(x: np.ndarray, u_: np.ndarray) -> np.ndarray:
        out: np.ndarray = A @ x + b * u_[0]
        return out

    errors = []
    for h in (0.1, 0.05):
        E = scipy.linalg.expm(np.block([[A, b[:, None] * u[0]], [np.zeros((1, 3))]]) * h)
        exact = E[:2, :2] @ x0 + E[:2, 2]
        errors.append(float(np.abs(rk4_step(f, x0, u, h) - exact).max()))
    assert errors[0] < 1e-5
    assert errors[0] / errors[1] == pytest.approx(32.0, rel=0.1)  # 2^5


def test_rk4_step_global_order_four_on_the_plant(heavy: VehicleParams) -> None:
    # Smooth case: D_quad = 0 (|nu| nu is not smooth at 0), with thrust, current and tumbling.
    p = dataclasses.replace(heavy, D_quad=np.zeros(6), thrusters=())
    x0 = state_vector([0, 0, 0], quat_from_euler(0.3, -0.2, 1.0), TUMBLING_NU)
    tau, current = np.array([20.0, -10.0, 5.0, 0.5, -0.3, 0.2]), np.array([0.3, 0.2, 0.1])
    reference = integrate(x0, tau, p, current, 2.0, h=0.000125)
    errors = [
        float(np.abs(integrate(x0, tau, p, current, 2.0, h=h) - reference).max())
        for h in (0.004, 0.002, 0.001)
    ]
    assert errors[0] < 1e-8
    assert errors[0] / errors[1] == pytest.approx(16.0, rel=0.05)
    assert errors[1] / errors[2] == pytest.approx(16.0, rel=0.05)


def test_integrate_step_is_rk4_of_derivative_then_normalised(heavy: VehicleParams) -> None:
    # The fast float path inside integrate and the public derivative are the same model.
    x0 = state_vector([1, 2, 3], quat_from_euler(0.3, -0.2, 1.0), TUMBLING_NU)
    tau, current = np.array([20.0, -10.0, 5.0, 0.5, -0.3, 0.2]), np.array([0.3, 0.2, 0.1])
    by_hand = rk4_step(lambda x, u: derivative(x, u, heavy, current), x0, tau, 0.002)
    by_hand[Q] /= np.linalg.norm(by_hand[Q])
    np.testing.assert_allclose(integrate(x0, tau, heavy, current, 0.002, h=0.002), by_hand,
                               rtol=0, atol=1e-15)  # fmt: skip


# --- step bookkeeping ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("duration", "h", "n", "h_last"),
    [
        (0.02, 0.001, 20, 0.001),
        (0.0125, 0.001, 13, 0.0005),
        (0.0004, 0.001, 1, 0.0004),
        (0.0, 0.001, 0, 0.0),
        (0.02 + 1e-12, 0.001, 20, 0.001 + 1e-12),  # a 1e-9 h remainder is folded in
        (60.0, 0.001, 60_000, 0.001),
    ],
)
def test_step_count(duration: float, h: float, n: int, h_last: float) -> None:
    got_n, got_last = step_count(duration, h)
    assert got_n == n
    assert got_last == pytest.approx(h_last, rel=1e-9, abs=1e-15)
    assert max(got_n - 1, 0) * h + got_last == pytest.approx(duration, rel=1e-12, abs=1e-15)


def test_shortened_last_step_lands_on_duration(heavy: VehicleParams) -> None:
    # 12.5 ms at h = 1 ms is 12 full steps and a 0.5 ms one: the same as doing them separately.
    x0 = state_vector([0, 0, 0], quat_from_euler(0.1, 0.2, 0.3), TUMBLING_NU)
    tau = np.array([50.0, 0, 0, 0, 0, 1.0])
    split = integrate(integrate(x0, tau, heavy, ZERO3, 0.012), tau, heavy, ZERO3, 0.0005, h=0.0005)
    # Bitwise equal but for h_last = 0.0125 - 12 * 0.001 = 0.0005000000000000004 s.
    np.testing.assert_allclose(integrate(x0, tau, heavy, ZERO3, 0.0125), split, rtol=0, atol=1e-16)


def test_zero_duration_returns_a_normalised_copy(heavy: VehicleParams) -> None:
    x0 = np.array([1, 2, 3, 1.0004, 0, 0, 0, 1, 2, 3, 4, 5, 6], dtype=np.float64)
    out = integrate(x0, ZERO6, heavy, ZERO3, 0.0)
    np.testing.assert_array_equal(out, [1, 2, 3, 1, 0, 0, 0, 1, 2, 3, 4, 5, 6])
    assert out is not x0
    assert x0[3] == 1.0004


# --- physics over time -----------------------------------------------------------------------


def test_energy_and_impulse_conserved_without_damping_or_restoring(
    conservative: VehicleParams,
) -> None:
    # D = 0, g = 0, tau = 0, no current: 1/2 nu^T M nu is constant (C(nu) is skew), and so are
    # the NED linear impulse R a and angular impulse R b + p_n x R a, [a; b] = M nu (Kirchhoff).
    M = plant_model(conservative).M
    x0 = state_vector([0.5, -1, 2], quat_from_euler(0.3, -0.2, 1.0), TUMBLING_NU)

    def invariants(x: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        R, a_b = rotation_matrix(x[Q]), M @ x[NU]
        lin = R @ a_b[:3]
        return kinetic_energy(x[NU], conservative), lin, R @ a_b[3:] + np.cross(x[:3], lin)

    E0, L0, H0 = invariants(x0)
    assert pytest.approx(3.79885, rel=1e-5) == E0  # J; a real tumble, not a rest state
    worst_E = worst_L = worst_H = 0.0
    for x in _run(x0, ZERO6, conservative, ZERO3, chunks=100, chunk=0.2):  # 20 s, h = 1 ms
        E, L, H = invariants(x)
        worst_E = max(worst_E, abs(E - E0) / E0)
        worst_L = max(worst_L, float(np.abs(L - L0).max()))
        worst_H = max(worst_H, float(np.abs(H - H0).max()))
    # Measured 2.5e-13, 3.4e-12 and 1.5e-11 with RK4 at h = 1 ms; bounds leave 400x margin.
    assert worst_E <= 1e-10
    assert worst_L <= 1e-9
    assert worst_H <= 1e-8


def test_constant_surge_force_terminal_speed(neutral: VehicleParams) -> None:
    # 13.7 u + 141 u^2 = 129 N gives u_ss = 0.9092 m/s. Neutral buoyancy keeps the motion pure
    # surge (see the next test for why that matters).
    u_ss = (-13.7 + math.sqrt(13.7**2 + 4 * 141.0 * 129.0)) / (2 * 141.0)
    assert u_ss == pytest.approx(0.91, abs=0.001)
    x0 = state_vector([0, 0, 0], [1, 0, 0, 0], ZERO6)
    x = integrate(x0, [129.0, 0, 0, 0, 0, 0], neutral, ZERO3, 10.0)
    assert x[7] == pytest.approx(u_ss, abs=1e-6)
    np.testing.assert_array_equal(x[8:13], np.zeros(5))
    assert x[0] == pytest.approx(9.0009, abs=0.01)  # ~10 s at u_ss, less the 0.14 s spin-up


def test_surge_speed_then_munk_pitch_up_on_default_vehicle(heavy: VehicleParams) -> None:
    # W - B = 0.98 N sinks the vehicle slightly; the added-mass Munk moment (Z_wdot - X_udot) u w
    # (12.3 u w N m) then beats the 1.32 N m restoring moment and pitches it up: open-loop full
    # surge on these parameters does not stay level. Surge speed is reached first, in ~1 s.
    x0 = state_vector([0, 0, 0], [1, 0, 0, 0], ZERO6)
    tau = np.array([129.0, 0, 0, 0, 0, 0])
    x1 = integrate(x0, tau, heavy, ZERO3, 1.0)
    assert x1[7] == pytest.approx(0.907, abs=0.005)
    assert math.degrees(_tilt(x1)) < 10.0
    x2 = integrate(x1, tau, heavy, ZERO3, 1.5)
    assert math.degrees(_tilt(x2)) > 45.0
    assert x2[11] > 0.5  # pitch rate q, rad/s, nose up


@pytest.mark.parametrize(
    ("vehicle", "angles", "duration", "max_tilt_deg"),
    [
        ("heavy", (60.0, 0.0), 60.0, 1.0),  # roll: quadratic damping only, slow (~1/t) decay
        ("heavy", (0.0, 60.0), 20.0, 0.01),  # pitch: linear damping 0.8 N m s, fast
        ("wu", (60.0, 0.0), 30.0, 0.1),  # r_g 2 cm below the CO, r_b = 0
        ("wu", (0.0, 60.0), 30.0, 0.1),
    ],
)
def test_vehicle_rights_itself(
    vehicle: str,
    angles: tuple[float, float],
    duration: float,
    max_tilt_deg: float,
    request: pytest.FixtureRequest,
) -> None:
    p: VehicleParams = request.getfixturevalue(vehicle)
    q0 = quat_from_euler(math.radians(angles[0]), math.radians(angles[1]), 0.3)
    x0 = state_vector([0, 0, 0], q0, ZERO6)
    assert math.degrees(_tilt(x0)) == pytest.approx(60.0, abs=1e-9)
    x = integrate(x0, ZERO6, p, ZERO3, duration - 5.0)
    tail = _run(x, ZERO6, p, ZERO3, chunks=50, chunk=0.1)  # the last 5 s, every 0.1 s
    assert max(math.degrees(_tilt(s)) for s in tail) < max_tilt_deg


@pytest.mark.parametrize("current", [[0.5, 0.0, 0.0], [0.3, -0.3, 0.2]])
def test_vehicle_at_rest_drifts_with_the_current(
    neutral: VehicleParams, current: list[float]
) -> None:
    v_c = np.array(current)
    x0 = state_vector([0, 0, 0], quat_from_euler(0.0, 0.0, 0.7), ZERO6)
    x = integrate(x0, ZERO6, neutral, v_c, 60.0)
    R = rotation_matrix(x[Q])
    nu_r = x[NU] - np.concatenate([R.T @ v_c, ZERO3])
    # Sway has no linear damping (Y_v = 0) and yaw none either: the last of nu_r decays ~1/t.
    assert float(np.abs(nu_r).max()) < 0.01
    np.testing.assert_allclose(R @ x[7:10], v_c, rtol=0, atol=0.005)
    np.testing.assert_allclose(x[:3] / 60.0, v_c, rtol=0, atol=0.05)  # it went with the water


def test_default_vehicle_drifts_and_sinks_at_its_terminal_rate(heavy: VehicleParams) -> None:
    # W - B = 0.982 N down: terminal heave speed from 33 w + 190 w^2 = 0.982, on top of the current.
    w_ss = (-33.0 + math.sqrt(33.0**2 + 4 * 190.0 * 0.982)) / (2 * 190.0)
    v_c = np.array([0.5, 0.0, 0.0])
    x0 = state_vector([0, 0, 0], quat_from_euler(0.0, 0.0, 0.7), ZERO6)
    x = integrate(x0, ZERO6, heavy, v_c, 60.0)
    v_ned = rotation_matrix(x[Q]) @ x[7:10]
    np.testing.assert_allclose(v_ned, [0.5, 0.0, w_ss], rtol=0, atol=0.005)
    assert v_ned[2] == pytest.approx(w_ss, abs=1e-4)
    assert w_ss == pytest.approx(0.02590, abs=1e-5)


def test_quaternion_norm_over_a_million_steps(conservative: VehicleParams) -> None:
    # Tumbling without damping for 1000 s = 10^6 steps of 1 ms; checked every 100 steps.
    x = state_vector([0, 0, 0], quat_from_euler(0.3, -0.2, 1.0), TUMBLING_NU)
    model = plant_model(conservative)
    worst = 0.0
    for _ in range(10_000):
        x = integrate(x, ZERO6, model, ZERO3, 0.1)
        worst = max(worst, abs(float(np.linalg.norm(x[Q])) - 1.0))
    assert worst <= 1e-9
    assert float(np.abs(x[10:13]).max()) > 0.1  # still tumbling at the end


# --- purity and bad input --------------------------------------------------------------------


def test_integrate_and_rk4_step_never_mutate_inputs(heavy: VehicleParams) -> None:
    x0 = state_vector([1, 2, 3], quat_from_euler(0.3, -0.2, 1.0), TUMBLING_NU)
    tau, current = np.array([20.0, -10.0, 5.0, 0.5, -0.3, 0.2]), np.array([0.3, 0.2, 0.1])
    copies = [a.copy() for a in (x0, tau, current)]
    for a in (x0, tau, current):
        a.setflags(write=False)
    out = integrate(x0, tau, heavy, current, 0.05)
    stepped = rk4_step(lambda x, u: derivative(x, u, heavy, current), x0, tau, 0.001)
    for a, c in zip((x0, tau, current), copies, strict=True):
        np.testing.assert_array_equal(a, c)
    assert out.flags.writeable
    assert stepped.flags.writeable
    assert not np.array_equal(out, x0)


def test_defaults() -> None:
    assert DEFAULT_STEP == 0.001
    assert MAX_STEP == 0.005


GOOD_X = np.array([0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0], dtype=np.float64)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"h": 0.006}, r"^h: expected a step of at most h_max = 0\.005 s, got 0\.006 s"),
        ({"h": 0.0}, r"^h: expected a finite number > 0, got 0\.0"),
        ({"h": -0.001}, r"^h: expected a finite number > 0"),
        ({"h": math.nan}, r"^h: expected a finite number, got nan"),
        ({"h_max": 0.0}, r"^h_max: expected a finite number > 0"),
        ({"duration": -1.0}, r"^duration: expected a finite number >= 0, got -1\.0"),
        ({"duration": math.inf}, r"^duration: expected a finite number, got inf"),
        ({"duration": "1"}, r"^duration: expected a finite number, got str '1'"),
        ({"duration": True}, r"^duration: expected a finite number, got bool True"),
        ({"x": GOOD_X[:7]}, r"^x: expected shape \(13,\), got \(7,\)"),
        ({"x": GOOD_X * 2.0}, r"^x\[3:7\] \(q\): expected a unit quaternion"),
        ({"tau": [0, 0, 0, 0, 0, math.nan]}, r"^tau: expected finite numbers"),
        ({"current": [[0.0, 0.0, 0.0]]}, r"^current: expected shape \(3,\), got \(1, 3\)"),
        ({"params": "bluerov2_heavy"}, r"^params: expected a VehicleParams or PlantModel, got str"),
    ],
)
def test_integrate_rejects_bad_input(
    heavy: VehicleParams, kwargs: dict[str, object], match: str
) -> None:
    args: dict[str, object] = {"x": GOOD_X, "tau": ZERO6, "params": heavy, "current": ZERO3,
                               "duration": 0.01}  # fmt: skip
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        integrate(**args)  # type: ignore[arg-type]


def test_h_max_can_be_raised_on_purpose(heavy: VehicleParams) -> None:
    # A coarse 10 ms step is refused by default and accepted when asked for; RK4 still agrees
    # with the 1 ms solution to 1e-6 on a gentle case.
    x0 = state_vector([0, 0, 0], quat_from_euler(0.2, 0.1, 0.0), [0.2, 0, 0, 0, 0, 0.1])
    fine = integrate(x0, ZERO6, heavy, ZERO3, 1.0)
    coarse = integrate(x0, ZERO6, heavy, ZERO3, 1.0, h=0.01, h_max=0.01)
    np.testing.assert_allclose(coarse, fine, rtol=0, atol=1e-6)


def test_rk4_step_rejects_bad_h_and_x() -> None:
    def f(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return -x

    with pytest.raises(ValueError, match=r"^h: expected a finite number > 0, got 0"):
        rk4_step(f, np.ones(2), np.zeros(0), 0)
    with pytest.raises(ValueError, match=r"^x: expected a finite 1-D array, got shape \(2, 2\)"):
        rk4_step(f, np.ones((2, 2)), np.zeros(0), 0.1)
    # One step of x_dot = -x is the degree-4 Taylor polynomial of exp(-h).
    taylor = 1 - 0.1 + 0.1**2 / 2 - 0.1**3 / 6 + 0.1**4 / 24
    np.testing.assert_allclose(rk4_step(f, [1.0], [], 0.1), [taylor], rtol=1e-15)
