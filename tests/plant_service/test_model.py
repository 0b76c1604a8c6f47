"""plant_service.model: the pieces, their composition and the current form, all with numbers."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from physics.kinetics import coriolis_matrix
from physics.quaternion import quat_from_euler, quat_multiply, rotation_matrix
from physics.vehicle import VehicleParams
from plant_service.model import (
    NU,
    P_N,
    STATE_SIZE,
    PlantModel,
    Q,
    added_mass_coriolis,
    current_in_body,
    damping,
    derivative,
    kinetic_energy,
    plant_model,
    quaternion_rate,
    restoring_forces,
    rigid_body_coriolis,
    split_state,
    state_vector,
)
from plant_service.reference import reference_derivative

SETTINGS = settings(max_examples=60, deadline=None)

# Bounded, physically sensible magnitudes: |v| <= 3 m/s, |omega| <= 3 rad/s, |tau| <= 200 N.
speeds = st.floats(-3.0, 3.0, allow_nan=False)
forces = st.floats(-200.0, 200.0, allow_nan=False)
currents = st.floats(-1.0, 1.0, allow_nan=False)
positions = st.floats(-100.0, 100.0, allow_nan=False)


@st.composite
def unit_quaternions(draw: st.DrawFn) -> np.ndarray:
    """Uniform-ish unit quaternions (scalar first), away from the zero vector before normalising."""
    q = np.array(draw(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4)))
    n = float(np.linalg.norm(q))
    if n < 0.1:
        q, n = np.array([1.0, 0.0, 0.0, 0.0]), 1.0
    return q / n


@st.composite
def states(draw: st.DrawFn) -> np.ndarray:
    """A plant state x (13,): p_n, unit q, nu, all bounded."""
    p_n = draw(st.lists(positions, min_size=3, max_size=3))
    nu = draw(st.lists(speeds, min_size=6, max_size=6))
    return np.concatenate([p_n, draw(unit_quaternions()), nu])


def vec(elements: st.SearchStrategy[float], n: int) -> st.SearchStrategy[np.ndarray]:
    """n-vectors of ``elements`` as float64 arrays."""
    return st.lists(elements, min_size=n, max_size=n).map(lambda v: np.array(v, dtype=np.float64))


# --- inertia and Coriolis -------------------------------------------------------------------


@pytest.mark.parametrize("name", ["heavy", "wu"])
def test_inertia_matrices_symmetric_positive_definite(
    name: str, request: pytest.FixtureRequest
) -> None:
    p: VehicleParams = request.getfixturevalue(name)
    model = plant_model(p)
    for A in (p.M_rb, p.M_a, p.M, model.M):
        np.testing.assert_allclose(A, A.T, rtol=0, atol=1e-12)
        assert np.linalg.eigvalsh(A).min() > 0.1  # smallest: K_pdot-ish entries ~0.1-0.4 kg m^2
    np.testing.assert_allclose(model.M @ model.M_inv, np.eye(6), rtol=0, atol=1e-12)


def test_inertia_matrices_pinned_heavy(heavy: VehicleParams) -> None:
    # r_g = 0: M = diag(m + added mass, I + added inertia), von Benzon et al. 2022, Table A1.
    expected = np.diag([19.86, 20.62, 32.18, 0.449, 0.365, 0.592])
    np.testing.assert_allclose(plant_model(heavy).M, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        plant_model(heavy).M_inv, np.diag(1.0 / np.diag(expected)), rtol=1e-12
    )


def test_wu_inertia_is_coupled_by_the_low_cg(wu: VehicleParams) -> None:
    # M_rb = [[m I, -m S(r_g)], [m S(r_g), I_g - m S(r_g)^2]] (Fossen 2021, Eq. 3.44), z_g = 0.02.
    mz = 11.5 * 0.02
    assert wu.M_rb[0, 4] == pytest.approx(mz, abs=1e-12)
    assert wu.M_rb[1, 3] == pytest.approx(-mz, abs=1e-12)
    assert wu.M_rb[3, 3] == pytest.approx(0.16 + 11.5 * 0.02**2, abs=1e-12)
    assert wu.W == 112.8
    assert wu.B == 114.8


@given(
    m=st.floats(1.0, 100.0),
    inertia=vec(st.floats(0.01, 5.0), 3),
    r_g=vec(st.floats(-0.2, 0.2), 3),
)
@SETTINGS
def test_rigid_body_inertia_spd_for_any_cg(
    heavy: VehicleParams, m: float, inertia: np.ndarray, r_g: np.ndarray
) -> None:
    p = dataclasses.replace(heavy, m=m, W=m * 9.82, I_g=np.diag(inertia), r_g=r_g, thrusters=())
    for A in (p.M_rb, p.M):
        np.testing.assert_allclose(A, A.T, rtol=0, atol=1e-12)
        assert np.linalg.eigvalsh(A).min() > 0.0


@given(nu=vec(speeds, 6))
@SETTINGS
def test_coriolis_matrices_skew_symmetric(
    heavy: VehicleParams, wu: VehicleParams, nu: np.ndarray
) -> None:
    for p in (heavy, wu):
        for C in (rigid_body_coriolis(nu, p), added_mass_coriolis(nu, p)):
            np.testing.assert_allclose(C + C.T, np.zeros((6, 6)), rtol=0, atol=1e-12)
            assert abs(float(nu @ C @ nu)) <= 1e-10  # no work done by Coriolis forces


def test_rigid_body_coriolis_pinned(heavy: VehicleParams) -> None:
    # r_g = 0: C_rb(nu) nu = [m omega x v; omega x (I_g omega)].
    nu = np.array([0.5, -0.2, 0.1, 0.3, -0.4, 0.2])
    v, w = nu[:3], nu[3:]
    I_g = np.diag([0.26, 0.23, 0.37])
    expected = np.concatenate([13.5 * np.cross(w, v), np.cross(w, I_g @ w)])
    np.testing.assert_allclose(
        rigid_body_coriolis(nu, heavy) @ nu, expected, rtol=1e-12, atol=1e-15
    )


def test_added_mass_coriolis_gives_the_munk_moment(heavy: VehicleParams) -> None:
    # Pure translation u, w: the pitch entry of C_a(nu) nu is (-X_udot + Z_wdot) u w.
    u, w = 0.9, 0.1
    c = added_mass_coriolis([u, 0, w, 0, 0, 0], heavy) @ np.array([u, 0, w, 0, 0, 0])
    np.testing.assert_allclose(c, [0, 0, 0, 0, (6.36 - 18.68) * u * w, 0], rtol=0, atol=1e-14)


# --- damping and restoring forces ------------------------------------------------------------


def test_damping_pinned(heavy: VehicleParams) -> None:
    nu_r = np.array([0.5, -0.2, 0.1, 0.3, -0.4, 0.2])
    expected = [
        13.7 * 0.5 + 141.0 * 0.25,
        -217.0 * 0.04,
        33.0 * 0.1 + 190.0 * 0.01,
        1.19 * 0.09,
        -0.8 * 0.4 - 0.47 * 0.16,
        1.5 * 0.04,
    ]
    np.testing.assert_allclose(damping(nu_r, heavy), expected, rtol=1e-12)


@given(nu_r=vec(speeds, 6))
@SETTINGS
def test_damping_odd_and_dissipative(heavy: VehicleParams, nu_r: np.ndarray) -> None:
    d = damping(nu_r, heavy)
    np.testing.assert_array_equal(damping(-nu_r, heavy), -d)
    assert float(nu_r @ d) >= 0.0


def test_restoring_forces_at_90_deg_pitch(heavy: VehicleParams) -> None:
    # W = 13.5 * 9.82 = 132.57 N, B = 1000 * 9.82 * 0.0134 = 131.588 N, CB 1 cm above the CG.
    g = restoring_forces(quat_from_euler(0.0, math.pi / 2, 0.0), heavy)
    np.testing.assert_allclose(g, [0.982, 0, 0, 0, 1.31588, 0], rtol=0, atol=1e-12)
    assert float(np.linalg.norm(g[:3])) == pytest.approx(0.98, abs=0.005)
    assert float(np.linalg.norm(g[3:])) == pytest.approx(1.32, abs=0.005)


def test_restoring_forces_level(heavy: VehicleParams) -> None:
    # Level, any heading: only the net weight W - B, along body z (down), and no moment.
    g = restoring_forces(quat_from_euler(0.0, 0.0, 2.0), heavy)
    np.testing.assert_allclose(g, [0, 0, -0.982, 0, 0, 0], rtol=0, atol=1e-12)


@given(
    phi=st.floats(-math.pi, math.pi),
    theta=st.floats(-math.pi / 2, math.pi / 2),
    psi=st.floats(-math.pi, math.pi),
)
@SETTINGS
def test_restoring_forces_match_euler_form_of_eq_4_6(
    heavy: VehicleParams, wu: VehicleParams, phi: float, theta: float, psi: float
) -> None:
    # Oracle: Fossen 2021 Eq. 4.6 in zyx Euler angles (as PythonVehicleSimulator's gvect).
    q = quat_from_euler(phi, theta, psi)
    sp, cp, st_, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    for p in (heavy, wu):
        W, B = p.W, p.B
        xg, yg, zg = p.r_g
        xb, yb, zb = p.r_b
        expected = [
            (W - B) * st_,
            -(W - B) * ct * sp,
            -(W - B) * ct * cp,
            -(yg * W - yb * B) * ct * cp + (zg * W - zb * B) * ct * sp,
            (zg * W - zb * B) * st_ + (xg * W - xb * B) * ct * cp,
            -(xg * W - xb * B) * ct * sp - (yg * W - yb * B) * st_,
        ]
        np.testing.assert_allclose(restoring_forces(q, p), expected, rtol=0, atol=1e-12)


# --- kinematics and current ------------------------------------------------------------------


@given(q=unit_quaternions(), omega=vec(speeds, 3))
@SETTINGS
def test_quaternion_rate_matches_finite_difference(q: np.ndarray, omega: np.ndarray) -> None:
    # q(t) = q0 (x) exp(omega t / 2) for constant body rate omega; central difference at t = 0.
    def q_at(t: float) -> np.ndarray:
        angle = float(np.linalg.norm(omega)) * t
        axis = omega / np.linalg.norm(omega) if angle else np.zeros(3)
        dq = np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])
        return quat_multiply(q, dq)

    dt = 1e-6
    rate = quaternion_rate(q, omega)
    np.testing.assert_allclose(rate, (q_at(dt) - q_at(-dt)) / (2 * dt), rtol=0, atol=1e-8)
    assert abs(float(q @ rate)) <= 1e-14  # tangent to the unit sphere


def test_current_in_body_pinned() -> None:
    # Heading east (yaw 90 deg): a north current comes from the vehicle's left, -y in the body.
    np.testing.assert_allclose(
        current_in_body(quat_from_euler(0.0, 0.0, math.pi / 2), [0.5, 0.0, 0.0]),
        [0.0, -0.5, 0.0],
        rtol=0,
        atol=1e-15,
    )


def test_kinetic_energy_pinned(heavy: VehicleParams) -> None:
    assert kinetic_energy([1, 0, 0, 0, 0, 0], heavy) == pytest.approx(0.5 * 19.86, rel=1e-12)
    assert kinetic_energy([0, 0, 0, 0, 0, 2], heavy) == pytest.approx(0.5 * 0.592 * 4, rel=1e-12)


# --- derivative ------------------------------------------------------------------------------


@given(x=states(), tau=vec(forces, 6), current=vec(currents, 3))
@SETTINGS
def test_derivative_matches_composition_of_pieces(
    heavy: VehicleParams, wu: VehicleParams, x: np.ndarray, tau: np.ndarray, current: np.ndarray
) -> None:
    for p in (heavy, wu):
        expected = reference_derivative(x, tau, p, current)
        got = derivative(x, tau, p, current)
        np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-9)


@given(x=states(), tau=vec(forces, 6), current=vec(currents, 3))
@SETTINGS
def test_derivative_is_the_relative_form_for_irrotational_current(
    heavy: VehicleParams, wu: VehicleParams, x: np.ndarray, tau: np.ndarray, current: np.ndarray
) -> None:
    # Fossen 2021, Ch. 10: with a constant irrotational current the model equals
    # M nu_r_dot + C(nu_r) nu_r + D(nu_r) nu_r + g(q) = tau, C from M = M_rb + M_a (Thm 3.2).
    # The mixed form "M nu_r_dot + C_rb(nu) nu + ..." is off from ours by exactly -M_rb nu_c_dot.
    for p in (heavy, wu):
        q, nu = x[Q], x[NU]
        v_c_b = rotation_matrix(q).T @ current
        nu_r = nu - np.concatenate([v_c_b, np.zeros(3)])
        nu_c_dot = np.concatenate([-np.cross(nu[3:], v_c_b), np.zeros(3)])
        nu_r_dot = derivative(x, tau, p, current)[NU] - nu_c_dot
        tail = damping(nu_r, p) + restoring_forces(q, p) - tau
        relative = p.M @ nu_r_dot + coriolis_matrix(p.M, nu_r) @ nu_r + tail
        np.testing.assert_allclose(relative, np.zeros(6), rtol=0, atol=1e-9)
        issue = (
            p.M @ nu_r_dot
            + rigid_body_coriolis(nu, p) @ nu
            + added_mass_coriolis(nu_r, p) @ nu_r
            + tail
        )
        np.testing.assert_allclose(issue, -p.M_rb @ nu_c_dot, rtol=0, atol=1e-9)


def test_drifting_with_the_current_is_an_equilibrium(neutral: VehicleParams) -> None:
    # Level, any heading, moving exactly with the water, no thrust, W = B: nothing accelerates.
    current = np.array([0.3, -0.4, 0.1])
    q = quat_from_euler(0.0, 0.0, 0.7)
    nu = np.concatenate([rotation_matrix(q).T @ current, np.zeros(3)])
    x_dot = derivative(state_vector([1, 2, 3], q, nu), np.zeros(6), neutral, current)
    np.testing.assert_allclose(x_dot[P_N], current, rtol=0, atol=1e-15)
    np.testing.assert_allclose(x_dot[Q], np.zeros(4), rtol=0, atol=0)
    np.testing.assert_allclose(x_dot[NU], np.zeros(6), rtol=0, atol=1e-15)


def test_derivative_pinned_surge_push(heavy: VehicleParams) -> None:
    # At rest, level: 129 N surge gives u_dot = 129 / (m - X_udot); W - B sinks it at 0.982 / 32.18.
    x = state_vector([0, 0, 0], [1, 0, 0, 0], np.zeros(6))
    x_dot = derivative(x, [129, 0, 0, 0, 0, 0], heavy, np.zeros(3))
    np.testing.assert_allclose(
        x_dot, [0, 0, 0, 0, 0, 0, 0, 129 / 19.86, 0, 0.982 / 32.18, 0, 0, 0], rtol=0, atol=1e-12
    )


def test_derivative_accepts_plant_model_and_lists(heavy: VehicleParams) -> None:
    x = state_vector([1, 2, 3], quat_from_euler(0.1, -0.2, 0.3), [0.2, 0.1, -0.1, 0.3, 0.2, -0.1])
    a = derivative(x, np.ones(6), heavy, [0.1, 0.2, 0.0])
    b = derivative(x.tolist(), [1.0] * 6, plant_model(heavy), (0.1, 0.2, 0.0))
    np.testing.assert_array_equal(a, b)
    assert a.shape == (STATE_SIZE,)


@given(x=states(), tau=vec(forces, 6), current=vec(currents, 3))
@SETTINGS
def test_wu_derivative_is_finite(
    wu: VehicleParams, x: np.ndarray, tau: np.ndarray, current: np.ndarray
) -> None:
    x_dot = derivative(x, tau, wu, current)
    assert x_dot.shape == (13,)
    assert bool(np.isfinite(x_dot).all())


@given(x=states(), tau=vec(forces, 6), current=vec(currents, 3))
@SETTINGS
def test_functions_never_mutate_their_inputs(
    heavy: VehicleParams, x: np.ndarray, tau: np.ndarray, current: np.ndarray
) -> None:
    copies = (x.copy(), tau.copy(), current.copy())
    for arr in (x, tau, current):
        arr.setflags(write=False)  # any write would raise
    derivative(x, tau, heavy, current)
    restoring_forces(x[Q], heavy)
    damping(x[NU], heavy)
    rigid_body_coriolis(x[NU], heavy)
    added_mass_coriolis(x[NU], heavy)
    current_in_body(x[Q], current)
    quaternion_rate(x[Q], x[10:13])
    kinetic_energy(x[NU], heavy)
    split_state(x)
    for arr, copy in zip((x, tau, current), copies, strict=True):
        np.testing.assert_array_equal(arr, copy)
    assert not heavy.M.flags.writeable
    assert not plant_model(heavy).M_inv.flags.writeable


# --- the cached model ------------------------------------------------------------------------


def test_plant_model_is_cached_per_params_object(heavy: VehicleParams) -> None:
    model = plant_model(heavy)
    assert plant_model(heavy) is model
    assert plant_model(model) is model
    other = dataclasses.replace(heavy, thrusters=())
    assert plant_model(other) is not model
    np.testing.assert_array_equal(plant_model(other).M_inv, model.M_inv)
    assert PlantModel(heavy).params is heavy


# --- state helpers ---------------------------------------------------------------------------


def test_state_vector_and_split_state_round_trip() -> None:
    x = state_vector([1, 2, 3], [1.0005, 0, 0, 0], [1, 2, 3, 4, 5, 6])
    np.testing.assert_array_equal(x, [1, 2, 3, 1, 0, 0, 0, 1, 2, 3, 4, 5, 6])  # q normalised
    p_n, q, nu = split_state(x)
    np.testing.assert_array_equal(p_n, [1, 2, 3])
    np.testing.assert_array_equal(q, [1, 0, 0, 0])
    np.testing.assert_array_equal(nu, [1, 2, 3, 4, 5, 6])
    p_n[0] = 99.0
    assert x[0] == 1.0  # split_state returns copies


# --- bad input -------------------------------------------------------------------------------


GOOD_X = [0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0]


@pytest.mark.parametrize(
    ("x", "tau", "current", "match"),
    [
        (GOOD_X[:12], np.zeros(6), np.zeros(3), r"^x: expected shape \(13,\), got \(12,\)"),
        (GOOD_X, np.zeros(5), np.zeros(3), r"^tau: expected shape \(6,\), got \(5,\)"),
        (GOOD_X, np.zeros(6), np.zeros(2), r"^current: expected shape \(3,\), got \(2,\)"),
        (GOOD_X, [0, 0, math.nan, 0, 0, 0], np.zeros(3), r"^tau: expected finite numbers"),
        (GOOD_X, np.zeros(6), [0, math.inf, 0], r"^current: expected finite numbers"),
        ([*GOOD_X[:7], math.nan, *GOOD_X[8:]], np.zeros(6), np.zeros(3), r"^x: expected finite"),
        ([0, 0, 0, 1.1, 0, 0, 0, 0, 0, 0, 0, 0, 0], np.zeros(6), np.zeros(3),
         r"^x\[3:7\] \(q\): expected a unit quaternion .* got norm 1\.1"),
        ([0] * 13, np.zeros(6), np.zeros(3), r"^x\[3:7\] \(q\): .* got norm 0"),
        ("abc", np.zeros(6), np.zeros(3), r"^x: expected 13 numbers"),
    ],
)  # fmt: skip
def test_derivative_rejects_bad_input(
    heavy: VehicleParams, x: object, tau: object, current: object, match: str
) -> None:
    with pytest.raises(ValueError, match=match):
        derivative(x, tau, heavy, current)  # type: ignore[arg-type]


def test_bad_params_and_piece_inputs_are_named(heavy: VehicleParams) -> None:
    with pytest.raises(ValueError, match=r"^params: expected a VehicleParams or PlantModel, got"):
        derivative(GOOD_X, np.zeros(6), {}, np.zeros(3))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"^params: expected a VehicleParams, got str"):
        PlantModel("bluerov2_heavy")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"^q: expected a unit quaternion .* got norm 2"):
        restoring_forces([2, 0, 0, 0], heavy)
    with pytest.raises(ValueError, match=r"^nu_r: expected shape \(6,\), got \(3,\)"):
        damping([1, 2, 3], heavy)
    with pytest.raises(ValueError, match=r"^omega: expected finite numbers"):
        quaternion_rate([1, 0, 0, 0], [0, math.nan, 0])
    with pytest.raises(ValueError, match=r"^nu: expected shape \(6,\)"):
        rigid_body_coriolis(np.zeros(7), heavy)
    with pytest.raises(ValueError, match=r"^p_n: expected shape \(3,\)"):
        state_vector([0, 0], [1, 0, 0, 0], np.zeros(6))
