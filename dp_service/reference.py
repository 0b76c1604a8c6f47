"""The control law of docs/control-law.md as plain numpy matrices: the readable statement.

``dp_service.kernel.law`` (which ``dp_service.controller.step`` runs) is a transcription of these
formulas into scalar float code with the block structure written out (R^-1 = R^T, T_e^-1 in
closed form, C(nu) nu without forming C); the tests hold the two equal to rounding. Nothing here
is on a hot path.

Conventions as in ``dp_service.controller``: eta = [x, y, z, qw, qx, qy, qz] (NED m, body->NED
unit quaternion scalar first), nu = [u, v, w, p, q, r] (body m/s, rad/s), tau = [X, Y, Z, K, M, N]
(body N, N m).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.linalg import block_diag

from dp_service.config import ControllerConfig
from interfaces.arrays import Mat6, Vec, Vec3, as_vector
from physics.kinetics import coriolis_matrix
from physics.quaternion import (
    check_unit_quaternion,
    quat_conj,
    quat_multiply,
    rotation_matrix,
    skew,
)

__all__ = ["error_jacobian", "error_jacobian_dot", "error_quaternion", "reference_step",
           "regressor"]  # fmt: skip


def _shortest_sign(ew: float, ex: float, ey: float, ez: float) -> float:
    """-1 if dq must be flipped for eta_e >= 0; at eta_e = 0 the first nonzero eps_e is made > 0."""
    if ew > 0.0:
        return 1.0
    if ew < 0.0:
        return -1.0
    for c in (ex, ey, ez):
        if c != 0.0:
            return 1.0 if c > 0.0 else -1.0
    return 1.0


def error_quaternion(q: npt.ArrayLike, q_d: npt.ArrayLike) -> Vec:
    """dq = q_d* x q = [eta_e, eps_e], normalised, with eta_e >= 0 (shortest rotation).

    q, q_d: (4,) scalar-first unit quaternions body to NED (near-unit ones are normalised).
    At eta_e = 0 exactly the first nonzero component of eps_e is made positive.
    """
    qa = check_unit_quaternion(as_vector(q, 4, "q"), "q")
    qb = check_unit_quaternion(as_vector(q_d, 4, "q_d"), "q_d")
    dq = quat_multiply(quat_conj(qb), qa)
    dq = dq / np.linalg.norm(dq)
    out: Vec = _shortest_sign(*dq.tolist()) * dq + 0.0
    return out


def error_jacobian(q: npt.ArrayLike, q_d: npt.ArrayLike) -> Mat6:
    """J_e = blockdiag(R(q), eta_e I + S(eps_e)) (docs/control-law.md (A*)): z1_dot = J_e nu.
    (6, 6)."""
    qa = check_unit_quaternion(as_vector(q, 4, "q"), "q")
    dq = error_quaternion(qa, q_d)
    J = np.zeros((6, 6))
    J[:3, :3] = rotation_matrix(qa)
    J[3:, 3:] = dq[0] * np.eye(3) + skew(dq[1:])
    return J


def error_jacobian_dot(q: npt.ArrayLike, q_d: npt.ArrayLike, omega: npt.ArrayLike) -> Mat6:
    """Jdot_e = blockdiag(R S(omega), 1/2 (S(T_e omega) - (eps_e^T omega) I)), (6, 6)
    (docs/control-law.md, alpha_dot).

    omega: (3,) body-frame angular velocity [p, q, r], rad/s; q_d constant (docs/control-law.md,
    A.4).
    """
    qa = check_unit_quaternion(as_vector(q, 4, "q"), "q")
    w: Vec3 = as_vector(omega, 3, "omega")
    dq = error_quaternion(qa, q_d)
    T_e = dq[0] * np.eye(3) + skew(dq[1:])
    Jd = np.zeros((6, 6))
    Jd[:3, :3] = rotation_matrix(qa) @ skew(w)
    Jd[3:, 3:] = 0.5 * (skew(T_e @ w) - float(dq[1:] @ w) * np.eye(3))
    return Jd


def regressor(nu: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Y(nu), (6, 12): row i is -nu_i at column 2i and -|nu_i| nu_i at 2i+1; D(nu) nu = -Y Theta."""
    n = as_vector(nu, 6, "nu")
    Y = np.zeros((6, 12))
    idx = np.arange(6)
    Y[idx, 2 * idx] = -n
    Y[idx, 2 * idx + 1] = -np.abs(n) * n
    return Y


def reference_step(config: ControllerConfig, theta_hat: Vec, tau_d_hat: Vec, eta: Vec, nu: Vec,
                   eta_d: Vec, dt: float) -> dict[str, Vec | float]:  # fmt: skip
    """One step of the bare law (docs/control-law.md, steps 1 and 2 and the adaptive extension)
    with generic matrices: no saturation, projection, freeze or singularity bound.

    Returns tau, the next theta_hat and tau_d_hat (forward Euler over dt, s), z1, z2, alpha,
    alpha_dot, eta_e and V = V1 + V2. New arrays; the arguments are not mutated.
    """
    p, q = eta[:3], eta[3:] / np.linalg.norm(eta[3:])
    p_d, q_d = eta_d[:3], eta_d[3:] / np.linalg.norm(eta_d[3:])
    dq = quat_multiply(quat_conj(q_d), q)
    dq = dq / np.linalg.norm(dq)
    if dq[0] < 0:
        dq = -dq
    eta_e, eps_e = dq[0], dq[1:]
    R = rotation_matrix(q)
    T_e = eta_e * np.eye(3) + skew(eps_e)
    J_e = block_diag(R, T_e)  # (A*)
    omega = nu[3:]
    Jdot_e = block_diag(R @ skew(omega), 0.5 * (skew(T_e @ omega) - (eps_e @ omega) * np.eye(3)))
    z1 = np.concatenate([p - p_d, 2 * eps_e])  # step 1
    K1, K2 = np.diag(config.K1), np.diag(config.K2)
    J_inv = np.linalg.inv(J_e)
    alpha = -J_inv @ K1 @ z1
    alpha_dot = J_inv @ Jdot_e @ J_inv @ K1 @ z1 - J_inv @ K1 @ J_e @ nu
    z2 = nu - alpha  # step 2
    Y = regressor(nu)
    M = config.M
    tau = (-J_e.T @ z1 - K2 @ z2 + M @ alpha_dot + coriolis_matrix(M, nu) @ nu
           - Y @ theta_hat - tau_d_hat)  # fmt: skip
    return {
        "tau": tau,
        "theta_hat": theta_hat + dt * np.diag(config.gamma_theta) @ Y.T @ z2,
        "tau_d_hat": tau_d_hat + dt * np.diag(config.gamma_d) @ z2,
        "z1": z1, "z2": z2, "alpha": alpha, "alpha_dot": alpha_dot, "eta_e": float(eta_e),
        "V": float(0.5 * z1 @ z1 + 0.5 * z2 @ M @ z2),
    }  # fmt: skip
