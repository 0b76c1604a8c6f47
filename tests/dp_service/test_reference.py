"""dp_service.reference: the matrix statement of the law, and the compiled law held equal to it."""

from __future__ import annotations

import numpy as np

from dp_service.config import ControllerConfig
from dp_service.controller import Estimates, step
from dp_service.reference import error_jacobian, error_quaternion, reference_step, regressor
from physics.quaternion import quat_multiply, rotation_matrix
from physics.vehicle import load_vehicle


def _config() -> ControllerConfig:
    M = load_vehicle("bluerov2_heavy_wu2018").M  # off-diagonal terms: the kernel's sparse path
    return ControllerConfig(M=M, K1=2.0, K2=[60.0, 60.0, 60.0, 6.0, 6.0, 6.0], gamma_theta=0.2,
                            gamma_d=20.0)  # fmt: skip


def test_the_compiled_law_is_the_reference_to_rounding() -> None:
    cfg = _config()
    rng = np.random.default_rng(14)
    for _ in range(50):
        q = rng.normal(size=4)
        q_d = rng.normal(size=4)
        eta = np.concatenate([rng.uniform(-5, 5, 3), q / np.linalg.norm(q)])
        eta_d = np.concatenate([rng.uniform(-5, 5, 3), q_d / np.linalg.norm(q_d)])
        if error_quaternion(eta[3:], eta_d[3:])[0] < 0.1:  # keep clear of the singularity bound
            continue
        nu, th, td = rng.uniform(-1, 1, 6), rng.uniform(0, 200, 12), rng.uniform(-20, 20, 6)
        args = [a.copy() for a in (th, td, eta, nu, eta_d)]
        ref = reference_step(cfg, *args, 0.01)
        for a, b in zip(args, (th, td, eta, nu, eta_d), strict=True):
            np.testing.assert_array_equal(a, b)  # not mutated
        tau, est, diag = step(cfg, Estimates(th, td), eta, nu, eta_d, 0.01)
        for got, want in ((tau, ref["tau"]), (est.theta_hat, ref["theta_hat"]),
                          (est.tau_d_hat, ref["tau_d_hat"]), (diag.z1, ref["z1"]),
                          (diag.z2, ref["z2"]), (diag.alpha_dot, ref["alpha_dot"])):  # fmt: skip
            scale = max(1.0, float(np.max(np.abs(want))))
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * scale)


def test_the_matrix_pieces() -> None:
    q = np.array([0.9, 0.1, -0.3, 0.2])
    q /= np.linalg.norm(q)
    q_d = np.array([1.0, 0.0, 0.0, 0.0])
    dq = error_quaternion(q, q_d)
    np.testing.assert_allclose(dq, q, atol=1e-15)  # q_d = identity: dq = q
    np.testing.assert_allclose(error_jacobian(q, q_d)[:3, :3], rotation_matrix(q), atol=1e-15)
    flipped = error_quaternion(-q, q_d)  # the same rotation: the shortest error is the same
    np.testing.assert_allclose(flipped, dq, atol=1e-15)
    np.testing.assert_allclose(error_quaternion(quat_multiply(q_d, q), q_d), dq, atol=1e-15)
    Y = regressor([1.0, -2.0, 0.0, 0.5, 0.0, 0.0])
    assert Y[0, 0] == -1.0 and Y[1, 3] == 4.0 and Y[3, 7] == -0.25 and Y.shape == (6, 12)
