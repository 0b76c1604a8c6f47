"""dp_service.controller: the law against a reference, its derivatives, Lyapunov, signs.

The reference, ``dp_service.reference``, states the law of docs/control-law.md with generic numpy
matrices (np.linalg.inv, block_diag, coriolis_matrix); the compiled law must match it to ~1e-12.
The closed-loop runs use exactly the model the law assumes (docs/control-law.md (A*), (B*)),
integrated by RK4 together with the continuous-time estimate dynamics.
"""

from __future__ import annotations

import math
import pickle
from dataclasses import FrozenInstanceError

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.linalg import block_diag

from dp_service.config import DEFAULT_CONFIG_PATH
from dp_service.controller import (
    ControllerConfig,
    Diagnostics,
    Estimates,
    diagnostics,
    step,
    step_values,
)
from dp_service.reference import (
    error_jacobian,
    error_jacobian_dot,
    error_quaternion,
    reference_step,
    regressor,
)
from physics.kinetics import coriolis_matrix
from physics.quaternion import (
    quat_angle,
    quat_conj,
    quat_from_euler,
    quat_multiply,
    rotation_matrix,
    skew,
)
from physics.vehicle import VehicleParams, load_vehicle

Arr = npt.NDArray[np.float64]
VEHICLES = ("bluerov2_heavy", "bluerov2_heavy_wu2018")  # diagonal M and M with r_g != 0


# --- fixtures and helpers ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def shipped() -> ControllerConfig:
    return ControllerConfig.from_toml(DEFAULT_CONFIG_PATH)


def bare_config(vehicle: VehicleParams, **kw: object) -> ControllerConfig:
    """Shipped gains on the vehicle's M with no guards, or with the guards given in kw."""
    args: dict[str, object] = {"M": vehicle.M, "K1": 2.0, "K2": [60.0, 60.0, 60.0, 6.0, 6.0, 6.0],
                               "gamma_theta": 0.2, "gamma_d": 20.0}  # fmt: skip
    args.update(kw)
    return ControllerConfig(**args)  # type: ignore[arg-type]


def random_quat(rng: np.random.Generator) -> Arr:
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def axis_angle_quat(axis: Arr, angle: float) -> Arr:
    n = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * n])


def random_case(rng: np.random.Generator, max_angle_deg: float = 170.0) -> tuple[Arr, ...]:
    """eta, nu, eta_d, theta_hat, tau_d_hat with an attitude error below max_angle_deg."""
    q_d = random_quat(rng)
    angle = math.radians(rng.uniform(0.0, max_angle_deg))
    q = quat_multiply(q_d, axis_angle_quat(rng.normal(size=3), angle))
    eta = np.concatenate([rng.uniform(-5, 5, 3), q])
    eta_d = np.concatenate([rng.uniform(-5, 5, 3), q_d])
    nu = rng.uniform(-1, 1, 6)
    return eta, nu, eta_d, rng.uniform(0, 200, 12), rng.uniform(-20, 20, 6)


def assert_close(actual: object, desired: object, rtol: float = 1e-12) -> None:
    d = np.asarray(desired, dtype=float)
    scale = max(1.0, float(np.max(np.abs(d))))
    np.testing.assert_allclose(np.asarray(actual, dtype=float), d, rtol=rtol, atol=rtol * scale)


class Run:
    """A closed-loop run of step() on the nominal model (A*), (B*), RK4 on the joint state."""

    def __init__(self, cfg: ControllerConfig, theta_star: Arr, tau_d_star: Arr, eta_d: Arr,
                 eta0: Arr, nu0: Arr, est0: Estimates, h: float, n: int) -> None:  # fmt: skip
        self.cfg, self.theta_star, self.tau_d_star, self.eta_d = cfg, theta_star, tau_d_star, eta_d
        x = np.concatenate([eta0, nu0, est0.theta_hat, est0.tau_d_hat])
        self.t = np.arange(n + 1) * h
        self.x = np.empty((n + 1, x.size))
        self.diag: list[Diagnostics] = []
        self.x[0] = x
        for k in range(n):
            self.x[k + 1] = self._rk4(self.x[k], h)
            self.x[k + 1, 3:7] /= np.linalg.norm(self.x[k + 1, 3:7])
        self.diag.append(self._f(self.x[n])[1])

    def _f(self, x: Arr) -> tuple[Arr, Diagnostics]:
        eta, nu = x[:7], x[7:13]
        est = Estimates(x[13:25], x[25:31])
        tau, _, diag = step(self.cfg, est, eta, nu, self.eta_d, 1.0)
        q = eta[3:] / np.linalg.norm(eta[3:])
        M = self.cfg.M
        nu_dot = np.linalg.solve(M, tau + self.tau_d_star - coriolis_matrix(M, nu) @ nu
                                 + regressor(nu) @ self.theta_star)  # fmt: skip
        xdot = np.concatenate([
            rotation_matrix(q) @ nu[:3],
            0.5 * quat_multiply(q, np.concatenate([[0.0], nu[3:]])),
            nu_dot,
            self.cfg.gamma_theta * (regressor(nu).T @ diag.z2),
            self.cfg.gamma_d * diag.z2,
        ])  # fmt: skip
        return xdot, diag

    def _rk4(self, x: Arr, h: float) -> Arr:
        k1, diag = self._f(x)
        self.diag.append(diag)
        k2 = self._f(x + 0.5 * h * k1)[0]
        k3 = self._f(x + 0.5 * h * k2)[0]
        k4 = self._f(x + h * k3)[0]
        out: Arr = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return out

    def lyapunov(self) -> Arr:
        """V = V1 + V2 + V_Theta + V_d at every node."""
        theta_err = self.x[:, 13:25] - self.theta_star
        tau_d_err = self.x[:, 25:31] - self.tau_d_star
        V12 = np.array([d.V for d in self.diag])
        V_theta = 0.5 * np.sum(theta_err**2 / self.cfg.gamma_theta, axis=1)
        V_d = 0.5 * np.sum(tau_d_err**2 / self.cfg.gamma_d, axis=1)
        out: Arr = V12 + V_theta + V_d
        return out

    def dissipation(self) -> Arr:
        """-z1^T K1 z1 - z2^T K2 z2 at every node (docs/control-law.md, step 2)."""
        return np.array([-(d.z1 * self.cfg.K1) @ d.z1 - (d.z2 * self.cfg.K2) @ d.z2
                         for d in self.diag])  # fmt: skip


def central_difference(x: Arr, h: float) -> Arr:
    """Five-point central difference (error O(h^4)) at the interior nodes 2 .. n-2."""
    out: Arr = (x[:-4] - 8 * x[1:-3] + 8 * x[3:-1] - x[4:]) / (12 * h)
    return out


@pytest.fixture(scope="module")
def run() -> Run:
    vehicle = load_vehicle("bluerov2_heavy_wu2018")  # non-diagonal M: the general code path
    cfg = bare_config(vehicle, gamma_theta=20.0, gamma_d=20.0)
    eta_d = np.concatenate([[1.0, -2.0, 3.0], quat_from_euler(0.1, -0.2, 0.5)])
    q0 = quat_multiply(eta_d[3:], axis_angle_quat(np.array([1.0, 2.0, -1.0]), math.radians(60)))
    eta0 = np.concatenate([eta_d[:3] + np.array([1.0, -0.5, 0.3]), q0])
    nu0 = np.array([0.2, -0.1, 0.05, 0.1, -0.05, 0.1])
    est0 = Estimates(0.5 * vehicle.theta_star, np.zeros(6))
    tau_d_star = np.array([5.0, -3.0, 2.0, 0.2, -0.1, 0.3])
    return Run(cfg, vehicle.theta_star, tau_d_star, eta_d, eta0, nu0, est0, h=2e-3, n=1500)


# --- the law equals its reference ---------------------------------------------------------------


def dense_spd_M() -> Arr:
    """A dense symmetric positive definite 6x6 M (every entry nonzero: the numpy code path)."""
    A = np.random.default_rng(31).normal(size=(6, 6))
    out: Arr = A @ A.T + np.diag([20.0, 20.0, 30.0, 0.5, 0.5, 0.5])
    return out


INERTIAS = {"diagonal": load_vehicle("bluerov2_heavy").M,
            "sparse": load_vehicle("bluerov2_heavy_wu2018").M, "dense": dense_spd_M()}  # fmt: skip


@pytest.mark.parametrize("inertia", INERTIAS)
def test_step_equals_reference_implementation(inertia: str) -> None:
    cfg = ControllerConfig(M=INERTIAS[inertia], K1=[1.0, 2.0, 3.0, 1.5, 2.5, 0.5],
                           K2=[60.0, 50.0, 40.0, 6.0, 5.0, 4.0], gamma_theta=np.arange(12.0),
                           gamma_d=[20.0, 10.0, 5.0, 1.0, 2.0, 3.0])  # fmt: skip
    rng = np.random.default_rng(7)
    for _ in range(300):
        eta, nu, eta_d, theta_hat, tau_d_hat = random_case(rng)
        dt = float(rng.uniform(1e-3, 0.1))
        tau, new, diag = step(cfg, Estimates(theta_hat, tau_d_hat), eta, nu, eta_d, dt)
        ref = reference_step(cfg, theta_hat, tau_d_hat, eta, nu, eta_d, dt)
        assert_close(tau, ref["tau"])
        assert_close(new.theta_hat, ref["theta_hat"])
        assert_close(new.tau_d_hat, ref["tau_d_hat"])
        for name in ("z1", "z2", "alpha", "alpha_dot", "eta_e", "V"):
            assert_close(getattr(diag, name), ref[name])
        assert_close(diag.V1 + diag.V2, diag.V, rtol=1e-15)
        assert not diag.singular
        assert not diag.projected
        assert not diag.saturated.any() and not diag.adaptation_frozen.any()
        np.testing.assert_array_equal(diag.tau_unsaturated, tau)


def test_non_acting_guards_leave_the_bare_law_bit_for_bit() -> None:
    vehicle = load_vehicle("bluerov2_heavy")
    bare = bare_config(vehicle)
    loose = bare_config(vehicle, tau_min=-1e9, tau_max=1e9, freeze_on_saturation=True,
                        theta_min=-1e9, theta_max=1e9, tau_d_max=1e9)  # fmt: skip
    rng = np.random.default_rng(3)
    for _ in range(50):
        eta, nu, eta_d, theta_hat, tau_d_hat = random_case(rng)
        est = Estimates(theta_hat, tau_d_hat)
        tau_a, new_a, _ = step(bare, est, eta, nu, eta_d, 0.05)
        tau_b, new_b, diag_b = step(loose, est, eta, nu, eta_d, 0.05)
        np.testing.assert_array_equal(tau_a, tau_b)
        np.testing.assert_array_equal(new_a.theta_hat, new_b.theta_hat)
        np.testing.assert_array_equal(new_a.tau_d_hat, new_b.tau_d_hat)
        assert not diag_b.saturated.any() and not diag_b.projected


def test_numpy_helpers_match_the_reference_matrices() -> None:
    rng = np.random.default_rng(11)
    for _ in range(50):
        q, q_d, omega = random_quat(rng), random_quat(rng), rng.normal(size=3)
        dq = error_quaternion(q, q_d)
        ref = quat_multiply(quat_conj(q_d), q)
        ref = np.sign(ref[0]) * ref / np.linalg.norm(ref)
        assert_close(dq, ref, rtol=1e-15)
        assert dq[0] >= 0
        T_e = dq[0] * np.eye(3) + skew(dq[1:])
        assert_close(error_jacobian(q, q_d), block_diag(rotation_matrix(q), T_e), rtol=1e-15)
        assert math.isclose(np.linalg.det(error_jacobian(q, q_d)), dq[0], abs_tol=1e-12)
        Jd = error_jacobian_dot(q, q_d, omega)
        assert_close(Jd[:3, :3], rotation_matrix(q) @ skew(omega), rtol=1e-15)
        np.testing.assert_array_equal(Jd[:3, 3:], 0.0)
        nu = rng.normal(size=6)
        theta = rng.uniform(0, 100, 12)
        D_nu = theta[0::2] * nu + theta[1::2] * np.abs(nu) * nu  # D(nu) nu, damping positive
        assert_close(-regressor(nu) @ theta, D_nu)


# --- derivatives against finite differences -----------------------------------------------------


def test_jdot_matches_central_difference_of_j_along_a_trajectory() -> None:
    rng = np.random.default_rng(5)
    h = 1e-6
    for _ in range(20):
        q0, q_d, omega = random_quat(rng), random_quat(rng), rng.normal(size=3)
        speed = float(np.linalg.norm(omega))

        def q_at(t: float, q0: Arr = q0, omega: Arr = omega, speed: float = speed) -> Arr:
            # exact solution of q_dot = 1/2 q x [0, omega] for a constant body rate
            return quat_multiply(q0, axis_angle_quat(omega, speed * t))

        for t in (0.0, 0.3, 1.1):
            if error_quaternion(q_at(t), q_d)[0] < 0.05:
                continue  # keep well away from the 180 deg flip
            fd = (error_jacobian(q_at(t + h), q_d) - error_jacobian(q_at(t - h), q_d)) / (2 * h)
            np.testing.assert_allclose(error_jacobian_dot(q_at(t), q_d, omega), fd, atol=2e-8)


def test_alpha_dot_matches_central_difference_of_alpha_along_closed_loop(run: Run) -> None:
    h = run.t[1] - run.t[0]
    alpha = np.array([d.alpha for d in run.diag])
    alpha_dot = np.array([d.alpha_dot for d in run.diag])
    fd = central_difference(alpha, h)
    scale = float(np.max(np.abs(alpha_dot)))
    assert scale > 0.5  # the run is not trivially at rest
    np.testing.assert_allclose(alpha_dot[2:-2], fd, atol=1e-6 * scale)


# --- Lyapunov -----------------------------------------------------------------------------------


def test_lyapunov_never_increases_and_vdot_matches_the_derivation(run: Run) -> None:
    V = run.lyapunov()
    h = run.t[1] - run.t[0]
    assert np.all(np.diff(V) <= 1e-10 * V[0])
    assert V[-1] < 0.5 * V[0]
    Vdot_fd = central_difference(V, h)
    Vdot = run.dissipation()[2:-2]
    assert float(np.max(-Vdot)) > 1.0
    np.testing.assert_allclose(Vdot_fd, Vdot, atol=1e-6 * float(np.max(-Vdot)))
    # the closed loop converges towards the set-point
    assert np.linalg.norm(run.diag[-1].z1) < 0.2 * np.linalg.norm(run.diag[0].z1)


def rng_gammas(n: int) -> list[float]:
    out: list[float] = np.random.default_rng(n).uniform(0.1, 30.0, n).tolist()
    return out


@pytest.mark.parametrize("inertia", INERTIAS)
def test_vdot_identity_holds_pointwise(inertia: str) -> None:
    """dV/dt of the joint system at random states equals -z1^T K1 z1 - z2^T K2 z2 exactly."""
    vehicle = load_vehicle("bluerov2_heavy")
    cfg = ControllerConfig(M=INERTIAS[inertia], K1=[1.0, 2.0, 3.0, 1.5, 2.5, 0.5],
                           K2=[60.0, 50.0, 40.0, 6.0, 5.0, 4.0], gamma_theta=rng_gammas(12),
                           gamma_d=rng_gammas(6))  # fmt: skip
    M = cfg.M
    rng = np.random.default_rng(13)
    tau_d_star = rng.uniform(-10, 10, 6)
    for _ in range(100):
        eta, nu, eta_d, theta_hat, tau_d_hat = random_case(rng)
        tau, _, d = step(cfg, Estimates(theta_hat, tau_d_hat), eta, nu, eta_d, 1.0)
        nu_dot = np.linalg.solve(M, tau + tau_d_star - coriolis_matrix(M, nu) @ nu
                                 + regressor(nu) @ vehicle.theta_star)  # fmt: skip
        J_e = error_jacobian(eta[3:], eta_d[3:])
        theta_hat_dot = cfg.gamma_theta * (regressor(nu).T @ d.z2)
        tau_d_hat_dot = cfg.gamma_d * d.z2
        Vdot = (d.z1 @ J_e @ nu + d.z2 @ M @ (nu_dot - d.alpha_dot)
                + (theta_hat - vehicle.theta_star) @ (theta_hat_dot / cfg.gamma_theta)
                + (tau_d_hat - tau_d_star) @ (tau_d_hat_dot / cfg.gamma_d))  # fmt: skip
        expected = -(d.z1 * cfg.K1) @ d.z1 - (d.z2 * cfg.K2) @ d.z2
        assert math.isclose(Vdot, expected, rel_tol=1e-9, abs_tol=1e-9)


# --- signs (in the spirit of the original implementation's suite) -------------------------------


def _tau(cfg: ControllerConfig, eta: Arr, eta_d: Arr, nu: Arr | None = None) -> Arr:
    tau, _, _ = step(cfg, Estimates.zero(), eta, np.zeros(6) if nu is None else nu, eta_d, 0.01)
    return tau


def _pose(p: list[float], phi: float = 0.0, theta: float = 0.0, psi: float = 0.0) -> Arr:
    return np.concatenate([p, quat_from_euler(phi, theta, psi)])


@pytest.mark.parametrize(("psi", "body_y_sign"), [(0.0, 0.0), (1.5, -1.0), (-1.5, 1.0)])
def test_goal_north_gives_north_force(shipped: ControllerConfig, psi: float,
                                      body_y_sign: float) -> None:  # fmt: skip
    tau = _tau(shipped, _pose([0, 0, 0], psi=psi), _pose([10, 0, 0], psi=psi))
    f_ned = rotation_matrix(quat_from_euler(0, 0, psi)) @ tau[:3]
    assert f_ned[0] > 10.0
    assert tau[0] > 0  # cos(psi) > 0 for all three headings
    assert np.sign(round(tau[1], 9)) == body_y_sign
    assert abs(tau[2]) < 1e-9 and np.all(np.abs(tau[3:]) < 1e-9)


def test_goal_north_without_saturation_points_exactly_north() -> None:
    cfg = bare_config(load_vehicle("bluerov2_heavy"))
    for psi in (0.0, 1.5, -1.5, 3.0):
        tau = _tau(cfg, _pose([0, 0, 0], psi=psi), _pose([10, 0, 0], psi=psi))
        f_ned = rotation_matrix(quat_from_euler(0, 0, psi)) @ tau[:3]
        # nu = 0: tau_lin = -(I + K2 K1) R^T (p - p_d) = 121 R^T [10, 0, 0]
        assert_close(f_ned, [1210.0, 0.0, 0.0])


@pytest.mark.parametrize("psi", [0.0, 0.7, 1.5, -1.5, -2.5, 3.1])
def test_goal_east_gives_east_force(shipped: ControllerConfig, psi: float) -> None:
    tau = _tau(shipped, _pose([0, 0, 0], psi=psi), _pose([0, 10, 0], psi=psi))
    f_ned = rotation_matrix(quat_from_euler(0, 0, psi)) @ tau[:3]
    assert f_ned[1] > 10.0


def test_deeper_goal_gives_downward_body_force(shipped: ControllerConfig) -> None:
    tau = _tau(shipped, _pose([0, 0, 1.0]), _pose([0, 0, 3.0]))
    assert tau[2] > 10.0
    tau_up = _tau(shipped, _pose([0, 0, 3.0]), _pose([0, 0, 1.0]))
    assert tau_up[2] < -10.0


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("angle", [1.0, -1.0])
def test_attitude_goal_gives_torque_of_its_sign(shipped: ControllerConfig, axis: int,
                                                angle: float) -> None:  # fmt: skip
    euler = [0.0, 0.0, 0.0]
    euler[axis] = angle
    tau = _tau(shipped, _pose([0, 0, 0]), _pose([0, 0, 0], *euler))
    assert np.sign(tau[3 + axis]) == np.sign(angle)
    assert abs(tau[3 + axis]) > 1.0
    others = [i for i in range(3, 6) if i != 3 + axis]
    assert np.all(np.abs(tau[others]) < 1e-9) and np.all(np.abs(tau[:3]) < 1e-9)


@pytest.mark.parametrize("axis", range(6))
def test_velocity_at_the_goal_is_braked(shipped: ControllerConfig, axis: int) -> None:
    pose = _pose([1.0, 2.0, 3.0], 0.1, -0.2, 0.3)
    nu = np.zeros(6)
    nu[axis] = 0.3
    tau = _tau(shipped, pose, pose, nu)
    assert tau[axis] < -1.0
    tau_neg = _tau(shipped, pose, pose, -nu)
    assert tau_neg[axis] > 1.0


def test_q_d_and_minus_q_d_give_the_same_tau() -> None:
    cfg = bare_config(load_vehicle("bluerov2_heavy_wu2018"))
    rng = np.random.default_rng(17)
    for _ in range(100):
        eta, nu, eta_d, theta_hat, tau_d_hat = random_case(rng, max_angle_deg=179.0)
        est = Estimates(theta_hat, tau_d_hat)
        flipped_d = np.concatenate([eta_d[:3], -eta_d[3:]])
        flipped = np.concatenate([eta[:3], -eta[3:]])
        tau, _, _ = step(cfg, est, eta, nu, eta_d, 0.01)
        np.testing.assert_array_equal(step(cfg, est, eta, nu, flipped_d, 0.01)[0], tau)
        np.testing.assert_array_equal(step(cfg, est, flipped, nu, eta_d, 0.01)[0], tau)


# --- guards -------------------------------------------------------------------------------------


def test_saturation_clips_and_flags() -> None:
    cfg = bare_config(load_vehicle("bluerov2_heavy"), tau_min=[-10, -10, -10, -1, -1, -1],
                      tau_max=[10, 20, 10, 1, 1, 1])  # fmt: skip
    eta, eta_d = _pose([0, 0, 0]), _pose([5.0, 0.0, -0.01], 0.0, 0.0, 0.05)
    tau, _, diag = step(cfg, Estimates.zero(), eta, np.zeros(6), eta_d, 0.01)
    ref = reference_step(cfg, np.zeros(12), np.zeros(6), eta, np.zeros(6), eta_d, 0.01)
    assert_close(diag.tau_unsaturated, ref["tau"])
    np.testing.assert_array_equal(diag.saturated, [True, False, False, False, False, False])
    np.testing.assert_array_equal(tau, [10.0, *diag.tau_unsaturated[1:]])
    assert diag.tau_unsaturated[0] > 10.0
    assert 0.5 < tau[5] < 1  # yaw goal +0.05 rad: about (1 + 12) 0.05 N m
    tau, _, diag = step(cfg, Estimates.zero(), eta_d, np.zeros(6), eta, 0.01)
    assert tau[0] == -10.0 and diag.saturated[0]


def test_freeze_holds_the_estimates_of_saturated_axes_only() -> None:
    vehicle = load_vehicle("bluerov2_heavy")
    lim = np.array([5.0, 1e6, 1e6, 1e6, 1e6, 1e6])
    cfg = bare_config(vehicle, tau_min=-lim, tau_max=lim, freeze_on_saturation=True)
    free = bare_config(vehicle, tau_min=-lim, tau_max=lim)
    rng = np.random.default_rng(19)
    eta, nu, eta_d, theta_hat, tau_d_hat = random_case(rng)
    eta_d[0] = eta[0] + 5.0  # a large surge demand
    est = Estimates(theta_hat, tau_d_hat)
    _, new, diag = step(cfg, est, eta, nu, eta_d, 0.1)
    _, new_free, diag_free = step(free, est, eta, nu, eta_d, 0.1)
    np.testing.assert_array_equal(diag.adaptation_frozen, [True, False, False, False, False, False])
    np.testing.assert_array_equal(diag_free.adaptation_frozen, np.zeros(6, dtype=bool))
    np.testing.assert_array_equal(diag_free.saturated, diag.saturated)
    np.testing.assert_array_equal(new.theta_hat[:2], theta_hat[:2])
    assert new.tau_d_hat[0] == tau_d_hat[0]
    np.testing.assert_array_equal(new.theta_hat[2:], new_free.theta_hat[2:])
    np.testing.assert_array_equal(new.tau_d_hat[1:], new_free.tau_d_hat[1:])
    assert np.all(new_free.theta_hat[:2] != theta_hat[:2])
    assert np.all(new.theta_hat[2:] != theta_hat[2:])  # the others keep adapting


def test_projection_keeps_the_estimates_in_bounds() -> None:
    vehicle = load_vehicle("bluerov2_heavy")
    theta_max = np.linspace(1.0, 12.0, 12)
    cfg = bare_config(vehicle, gamma_theta=1e4, gamma_d=1e4, theta_min=0.0, theta_max=theta_max,
                      tau_d_max=[1, 2, 3, 0.1, 0.2, 0.3])  # fmt: skip
    bare = bare_config(vehicle, gamma_theta=1e4, gamma_d=1e4)
    rng = np.random.default_rng(23)
    acted = 0
    for _ in range(100):
        eta, nu, eta_d, _, _ = random_case(rng)
        est = Estimates(rng.uniform(0, 1, 12) * theta_max, rng.uniform(-0.1, 0.1, 6))
        _, new, diag = step(cfg, est, eta, nu, eta_d, 0.1)
        _, raw, _ = step(bare, est, eta, nu, eta_d, 0.1)
        assert np.all(new.theta_hat >= 0) and np.all(new.theta_hat <= theta_max)
        assert np.all(np.abs(new.tau_d_hat) <= [1, 2, 3, 0.1, 0.2, 0.3])
        np.testing.assert_array_equal(new.theta_hat, np.clip(raw.theta_hat, 0, theta_max))
        clipped = not (np.array_equal(new.theta_hat, raw.theta_hat)
                       and np.array_equal(new.tau_d_hat, raw.tau_d_hat))  # fmt: skip
        assert diag.projected == clipped
        acted += clipped
    assert acted > 50


def test_projection_inside_the_bounds_is_the_bare_update() -> None:
    vehicle = load_vehicle("bluerov2_heavy")
    cfg = bare_config(vehicle, theta_min=0.0, theta_max=1e3, tau_d_max=1e3)
    est = Estimates(np.full(12, 10.0), np.zeros(6))
    eta, eta_d, nu = _pose([0, 0, 0]), _pose([1, 0, 0]), np.array([0.1, 0, 0, 0, 0, 0])
    _, new, diag = step(cfg, est, eta, nu, eta_d, 0.01)
    _, raw, _ = step(bare_config(vehicle), est, eta, nu, eta_d, 0.01)
    assert not diag.projected
    np.testing.assert_array_equal(new.theta_hat, raw.theta_hat)
    assert new.theta_hat[0] != 10.0


@pytest.mark.parametrize("eta_e", [0.0, 1e-12, 1e-6, 0.03])
def test_near_180_degrees_is_finite_and_flagged(shipped: ControllerConfig, eta_e: float) -> None:
    cfg = bare_config(load_vehicle("bluerov2_heavy"))
    rng = np.random.default_rng(29)
    for c in (cfg, shipped):
        for _ in range(10):
            q_d = random_quat(rng)
            axis = rng.normal(size=3)
            dq = np.concatenate([[eta_e], math.sqrt(1 - eta_e**2) * axis / np.linalg.norm(axis)])
            eta = np.concatenate([[0.0, 0.0, 0.0], quat_multiply(q_d, dq)])
            eta_d = np.concatenate([[1.0, 0.0, 0.0], q_d])
            nu = rng.uniform(-1, 1, 6)
            tau, new, diag = step(c, Estimates.zero(), eta, nu, eta_d, 0.01)
            assert diag.singular
            assert math.isclose(diag.eta_e, eta_e, abs_tol=1e-9)
            for arr in (tau, new.theta_hat, new.tau_d_hat, diag.alpha, diag.alpha_dot, diag.z2):
                assert np.all(np.isfinite(arr))
            # |alpha_omega| <= |K1 2 eps_e| / eta_e_min: bounded by the configured minimum
            assert np.linalg.norm(diag.alpha[3:]) <= 2.0 * 2.0 / 0.05 + 1e-9


def test_exactly_180_degrees_is_sign_invariant() -> None:
    cfg = bare_config(load_vehicle("bluerov2_heavy"))
    eta = _pose([0, 0, 0])
    eta_d = np.array([0.0, 0.0, 0.0, 0.0, 0.6, 0.0, 0.8])  # 180 deg about [0.6, 0, 0.8]
    minus_d = np.concatenate([eta_d[:3], -eta_d[3:]])
    tau_a, _, diag = step(cfg, Estimates.zero(), eta, np.zeros(6), eta_d, 0.01)
    tau_b, _, _ = step(cfg, Estimates.zero(), eta, np.zeros(6), minus_d, 0.01)
    np.testing.assert_array_equal(tau_a, tau_b)
    assert diag.eta_e == 0.0 and diag.singular
    np.testing.assert_allclose(diag.z1[3:], [1.2, 0.0, 1.6])  # first nonzero eps_e made > 0


@pytest.mark.parametrize("angle_deg", [90.0, 170.0, 174.0])
def test_large_errors_below_the_bound_are_the_bare_law(angle_deg: float) -> None:
    cfg = bare_config(load_vehicle("bluerov2_heavy"))
    q_d = quat_from_euler(0.2, 0.1, -0.4)
    eta = np.concatenate([[0.5, 0.5, 0.5], quat_multiply(q_d, axis_angle_quat(
        np.array([1.0, -1.0, 2.0]), math.radians(angle_deg)))])  # fmt: skip
    eta_d = np.concatenate([[0.0, 0.0, 0.0], q_d])
    nu = np.array([0.1, 0.2, -0.1, 0.3, -0.2, 0.1])
    theta_hat, tau_d_hat = np.full(12, 5.0), np.ones(6)
    tau, _, diag = step(cfg, Estimates(theta_hat, tau_d_hat), eta, nu, eta_d, 0.01)
    assert not diag.singular
    assert_close(tau, reference_step(cfg, theta_hat, tau_d_hat, eta, nu, eta_d, 0.01)["tau"])


# --- properties ---------------------------------------------------------------------------------

finite = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)
quats = st.lists(st.floats(min_value=-1.0, max_value=1.0), min_size=4, max_size=4).filter(
    lambda c: sum(x * x for x in c) > 1e-3)  # fmt: skip
CONFIGS = {
    False: bare_config(load_vehicle("bluerov2_heavy_wu2018")),
    True: ControllerConfig.from_toml(DEFAULT_CONFIG_PATH),
}


def _vec(n: int, bound: float) -> st.SearchStrategy[list[float]]:
    return st.lists(st.floats(min_value=-bound, max_value=bound), min_size=n, max_size=n)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(p=_vec(3, 100.0), q=quats, p_d=_vec(3, 100.0), q_d=quats, nu=_vec(6, 5.0),
       theta=_vec(12, 500.0), tau_d=_vec(6, 100.0),
       dt=st.floats(min_value=1e-4, max_value=1.0), guarded=st.booleans())  # fmt: skip
def test_tau_is_finite_and_inputs_are_untouched(
    p: list[float], q: list[float], p_d: list[float], q_d: list[float], nu: list[float],
    theta: list[float], tau_d: list[float], dt: float, guarded: bool,
) -> None:  # fmt: skip
    qa = np.array(q) / np.linalg.norm(q)
    qb = np.array(q_d) / np.linalg.norm(q_d)
    assume(quat_angle(qa, qb) < math.radians(179.0))
    cfg = CONFIGS[guarded]
    eta, eta_d, nu_arr = np.concatenate([p, qa]), np.concatenate([p_d, qb]), np.array(nu)
    est = Estimates(theta, tau_d)
    before = [a.copy() for a in (eta, eta_d, nu_arr, est.theta_hat, est.tau_d_hat, cfg.M)]
    tau, new, diag = step(cfg, est, eta, nu_arr, eta_d, dt)
    for arr in (tau, new.theta_hat, new.tau_d_hat, diag.z1, diag.z2, diag.alpha_dot,
                diag.tau_unsaturated):  # fmt: skip
        assert arr.shape == (arr.size,) and np.all(np.isfinite(arr))
    assert math.isfinite(diag.V) and diag.V >= 0
    after = (eta, eta_d, nu_arr, est.theta_hat, est.tau_d_hat, cfg.M)
    for b, a in zip(before, after, strict=True):
        np.testing.assert_array_equal(a, b)
    for out in (tau, new.theta_hat, new.tau_d_hat):
        for inp in (eta, eta_d, nu_arr, est.theta_hat, est.tau_d_hat):
            assert not np.shares_memory(out, inp)
    assert new is not est


@settings(max_examples=100, deadline=None)
@given(nu=_vec(6, 10.0), vehicle_name=st.sampled_from(VEHICLES))
def test_coriolis_is_skew_symmetric(nu: list[float], vehicle_name: str) -> None:
    M = INERTIAS["diagonal" if vehicle_name == "bluerov2_heavy" else "sparse"]
    n = np.array(nu)
    C = coriolis_matrix(M, n)
    scale = max(1.0, float(np.abs(M).max() * np.abs(n).max() ** 2))
    assert abs(n @ C @ n) <= 1e-12 * scale
    np.testing.assert_allclose(C + C.T, 0.0, atol=1e-14 * scale)


@pytest.mark.parametrize("vehicle_name", VEHICLES)
def test_inertia_is_symmetric_positive_definite(vehicle_name: str) -> None:
    M = load_vehicle(vehicle_name).M
    np.testing.assert_array_equal(M, M.T)
    assert np.linalg.eigvalsh(M).min() > 0.1
    M_cfg = ControllerConfig.from_toml(DEFAULT_CONFIG_PATH, vehicle=vehicle_name).M
    np.testing.assert_array_equal(M_cfg, M)


# --- estimates and outputs ----------------------------------------------------------------------


def test_estimates_are_validated_copied_and_read_only() -> None:
    zero = Estimates.zero()
    np.testing.assert_array_equal(zero.theta_hat, np.zeros(12))
    np.testing.assert_array_equal(zero.tau_d_hat, np.zeros(6))
    src = np.arange(12.0)
    est = Estimates(src, [1, 2, 3, 4, 5, 6])
    src[0] = 99.0
    assert est.theta_hat[0] == 0.0 and est.tau_d_hat.dtype == np.float64
    with pytest.raises(ValueError, match="read-only"):
        est.theta_hat[0] = 1.0
    with pytest.raises(FrozenInstanceError):
        est.theta_hat = np.zeros(12)  # type: ignore[misc]
    with pytest.raises(ValueError, match=r"theta_hat: expected shape \(12,\), got \(6,\)"):
        Estimates(np.zeros(6), np.zeros(6))
    with pytest.raises(ValueError, match="tau_d_hat: expected finite"):
        Estimates(np.zeros(12), [0, 0, math.nan, 0, 0, 0])


def test_estimates_pickle_to_a_read_only_copy() -> None:
    est = Estimates(np.arange(12.0), np.ones(6))
    copy = pickle.loads(pickle.dumps(est))
    np.testing.assert_array_equal(copy.theta_hat, np.arange(12.0))
    np.testing.assert_array_equal(copy.tau_d_hat, np.ones(6))
    assert not copy.theta_hat.flags.writeable and not copy.tau_d_hat.flags.writeable


def test_new_estimates_are_read_only_and_tau_is_writable(shipped: ControllerConfig) -> None:
    tau, new, _ = step(shipped, Estimates.zero(), _pose([0, 0, 0]), np.zeros(6), _pose([1, 0, 0]),
                       0.1)  # fmt: skip
    assert tau.dtype == np.float64 and tau.shape == (6,) and tau.flags.writeable
    assert not new.theta_hat.flags.writeable and not new.tau_d_hat.flags.writeable
    assert new.theta_hat.shape == (12,) and new.tau_d_hat.shape == (6,)


def test_near_unit_quaternions_are_normalised(shipped: ControllerConfig) -> None:
    eta, eta_d = _pose([0, 0, 0], 0.3, -0.2, 1.0), _pose([1, 2, 3], -0.1, 0.1, 0.5)
    nu = np.array([0.1, 0, 0, 0, 0, 0.1])
    scaled, scaled_d = eta.copy(), eta_d.copy()
    scaled[3:] *= 1 + 9e-4
    scaled_d[3:] *= 1 - 9e-4
    a = step(shipped, Estimates.zero(), eta, nu, eta_d, 0.1)[0]
    b = step(shipped, Estimates.zero(), scaled, nu, scaled_d, 0.1)[0]
    np.testing.assert_allclose(b, a, rtol=1e-14, atol=1e-12)


def test_list_inputs_are_accepted(shipped: ControllerConfig) -> None:
    eta, eta_d = _pose([0, 0, 0]), _pose([1, 0, 0])
    a = step(shipped, Estimates.zero(), eta, np.zeros(6), eta_d, 0.1)[0]
    b = step(shipped, Estimates.zero(), eta.tolist(), [0] * 6, tuple(eta_d), np.float64(0.1))[0]
    np.testing.assert_allclose(b, a, rtol=1e-6)


# --- bad input ----------------------------------------------------------------------------------

GOOD = {"eta": _pose([0, 0, 0]), "nu": np.zeros(6), "eta_d": _pose([1, 0, 0]), "dt": 0.01}
NAN, INF = math.nan, math.inf
BAD_POSES: list[tuple[object, str]] = [
    (np.zeros(6), r"expected shape \(7,\), got \(6,\)"),
    (np.zeros((7, 1)), r"expected shape \(7,\), got \(7, 1\)"),
    ([0, 0, NAN, 1, 0, 0, 0], "expected finite numbers"),
    ([0, 0, 0, 1, 0, INF, 0], "expected finite numbers"),
    ([0, 0, -INF, 1, 0, 0, 0], "expected finite numbers"),
    ([0, 0, 0, 0, 0, 0, 0], "expected a unit quaternion .* got norm 0"),
    ([0, 0, 0, 2, 0, 0, 0], "expected a unit quaternion .* got norm 2"),
    ([0, 0, 0, 0.99, 0, 0, 0], "expected a unit quaternion .* got norm 0.99"),
    ("abcdefg", "expected 7 numbers"),
    (None, r"expected shape \(7,\)"),
]


@pytest.mark.parametrize("name", ["eta", "eta_d"])
@pytest.mark.parametrize(("value", "why"), BAD_POSES)
def test_bad_pose_raises_naming_it(shipped: ControllerConfig, name: str, value: object,
                                   why: str) -> None:  # fmt: skip
    args = dict(GOOD, **{name: value})
    with pytest.raises(ValueError, match=rf"^{name}(\[3:7\] \(quaternion\))?: {why}"):
        step(shipped, Estimates.zero(), **args)  # type: ignore[arg-type]


@pytest.mark.parametrize(("value", "why"), [
    (np.zeros(7), r"expected shape \(6,\), got \(7,\)"),
    ([0, NAN, 0, 0, 0, 0], "expected finite numbers"),
    ([0, 0, 0, INF, 0, 0], "expected finite numbers"),
    ([0, 0, 0, -INF, NAN, 0], "expected finite numbers"),
    ("uvwpqr", "expected 6 numbers"),
])  # fmt: skip
def test_bad_nu_raises_naming_it(shipped: ControllerConfig, value: object, why: str) -> None:
    with pytest.raises(ValueError, match=rf"^nu: {why}"):
        step(shipped, Estimates.zero(), GOOD["eta"], value, GOOD["eta_d"], 0.01)  # type: ignore[arg-type]


@pytest.mark.parametrize("dt", [0.0, -0.01, NAN, INF, -INF, "0.1", None, True, [0.1]])
def test_bad_dt_raises_naming_it(shipped: ControllerConfig, dt: object) -> None:
    with pytest.raises(ValueError, match=r"^dt: expected a finite time step > 0 s"):
        step(shipped, Estimates.zero(), GOOD["eta"], GOOD["nu"], GOOD["eta_d"], dt)  # type: ignore[arg-type]


def test_estimates_of_the_wrong_type_raise(shipped: ControllerConfig) -> None:
    with pytest.raises(TypeError, match=r"^estimates: expected an Estimates, got tuple"):
        step(shipped, (np.zeros(12), np.zeros(6)), **GOOD)  # type: ignore[arg-type]


@pytest.mark.parametrize("guards", ["shipped", "bare", "all"])
def test_step_values_is_step_bit_for_bit_and_leaves_its_lists_alone(
    shipped: ControllerConfig, guards: str
) -> None:
    vehicle = load_vehicle("bluerov2_heavy")
    cfg = {"shipped": shipped, "bare": bare_config(vehicle),
           "all": bare_config(vehicle, tau_min=-30.0, tau_max=30.0, freeze_on_saturation=True,
                              theta_min=0.0, theta_max=150.0, tau_d_max=10.0)}[guards]  # fmt: skip
    rng = np.random.default_rng(11)
    for _ in range(300):
        eta, nu, eta_d, th, td = random_case(rng, max_angle_deg=179.9)
        args = [th.tolist(), td.tolist(), eta.tolist(), nu.tolist(), eta_d.tolist()]
        before = [list(a) for a in args]
        tau, th_new, td_new, raw = step_values(cfg, *args, 0.01)
        assert args == before
        ref_tau, ref_est, ref_diag = step(cfg, Estimates(th, td), eta, nu, eta_d, 0.01)
        assert tau == ref_tau.tolist()
        assert th_new == ref_est.theta_hat.tolist() and td_new == ref_est.tau_d_hat.tolist()
        diag = diagnostics(raw)
        for name in Diagnostics.__slots__:
            assert np.array_equal(getattr(diag, name), getattr(ref_diag, name)), name
