"""Adaptive backstepping quaternion DP control law: one pure step (the seed, all equations).

Model the law assumes (seed A*, B*): eta_dot = J_e(eta) nu and
M nu_dot + C(nu) nu - Y(nu) Theta* = tau + tau_d*, with

- eta = [x, y, z, qw, qx, qy, qz]: NED position (m) and the body-to-NED unit quaternion;
  nu = [u, v, w, p, q, r]: body-frame velocity (m/s, rad/s); tau = [X, Y, Z, K, M, N]: body-frame
  wrench (N, N m).
- the error quaternion dq = q_d* x q = [eta_e, eps_e], normalised and sign-flipped so that
  eta_e >= 0 (the shortest rotation); z1 = [p - p_d; 2 eps_e];
- J_e = blockdiag(R(q), T_e), T_e = eta_e I + S(eps_e), det J_e = eta_e;
- alpha = -J_e^-1 K1 z1, z2 = nu - alpha,
  alpha_dot = J_e^-1 Jdot_e J_e^-1 K1 z1 - J_e^-1 K1 J_e nu with the closed form
  Jdot_e = blockdiag(R S(omega), 1/2 (S(T_e omega) - (eps_e^T omega) I));
- tau = -J_e^T z1 - K2 z2 + M alpha_dot + C(nu) nu - Y(nu) Theta_hat - tau_d_hat;
- Theta_hat_dot = Gamma_theta Y(nu)^T z2, tau_d_hat_dot = Gamma_d z2, integrated by forward Euler
  over dt after tau is computed (tau uses the estimates from before the update).

Y(nu) (6 x 12) holds -nu_i at column 2i and -|nu_i| nu_i at column 2i+1 of row i, so
D(nu) nu = -Y(nu) Theta and Theta_hat estimates the physical (positive) damping coefficients
[d_lin_1, d_quad_1, ..., d_lin_6, d_quad_6] (compare ``VehicleParams.theta_star``).

C(nu) is Fossen 2021 Thm 3.2 (Eq. 3.46) built from the full M = M_rb + M_a
(``interfaces.kinetics``). The original C++ implementation's C(nu) is rigid-body only, drops the
m w x v term and flips the gyroscopic sign; ours follows Fossen, which is what makes
nu^T C(nu) nu = 0 and the seed's Lyapunov argument hold.

Practical guards, each off unless configured (``ControllerConfig``): per-axis saturation of tau,
a box projection of the estimates, and a per-axis freeze of adaptation while that axis saturates
(Theta_hat[2i:2i+2] and tau_d_hat[i]). With none configured, ``step`` is the bare law.

The one guard always in force is the singularity bound: near a 180 deg attitude error eta_e -> 0
and J_e^-1 blows up, so every J_e^-1 uses T_b = max(eta_e, eta_e_min) I + S(eps_e) instead of T_e
(its exact inverse, so above the bound nothing changes; the default 0.05 acts only beyond
174.3 deg). ``Diagnostics.singular`` says when it acted. At exactly 180 deg both
directions are shortest; the tie is broken so that q_d and -q_d still give the same tau.

Implementation: the public ``step`` validates its inputs once and then runs the law on Python
floats using the block structure (R^-1 = R^T; T^-1 in closed form), because numpy's per-call
overhead dominates on 3-vectors. ``error_quaternion``, ``error_jacobian``,
``error_jacobian_dot`` and ``regressor`` are the same formulas as plain numpy matrices.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from dp_service.config import ControllerConfig
from interfaces.arrays import Mat6, Vec, Vec3, Vec6, as_vector
from interfaces.quaternion import (
    QUAT_NORM_TOLERANCE,
    check_unit_quaternion,
    quat_conj,
    quat_multiply,
    rotation_matrix,
    skew,
)

__all__ = [
    "ControllerConfig",
    "Diagnostics",
    "Estimates",
    "error_jacobian",
    "error_jacobian_dot",
    "error_quaternion",
    "regressor",
    "step",
]


@dataclass(frozen=True, eq=False, init=False, slots=True)
class Estimates:
    """The adaptive states: read-only float64 arrays, validated and copied on construction.

    Attributes:
        theta_hat: (12,) damping estimate [d_lin_1, d_quad_1, ..., d_lin_6, d_quad_6]
            (N s/m, N s^2/m^2 for 1..3; N m s/rad, N m s^2/rad^2 for 4..6).
        tau_d_hat: (6,) body-frame disturbance estimate, N and N m.
    """

    theta_hat: Vec
    tau_d_hat: Vec6

    def __init__(self, theta_hat: npt.ArrayLike, tau_d_hat: npt.ArrayLike) -> None:
        """Copy and check: (12,) and (6,) finite numbers, else ValueError naming the field."""
        theta = as_vector(theta_hat, 12, "theta_hat")
        tau_d = as_vector(tau_d_hat, 6, "tau_d_hat")
        theta.setflags(write=False)
        tau_d.setflags(write=False)
        object.__setattr__(self, "theta_hat", theta)
        object.__setattr__(self, "tau_d_hat", tau_d)

    def __reduce__(self) -> tuple[type[Estimates], tuple[Vec, Vec6]]:
        """Pickle through the constructor, so a copy is validated and read-only too."""
        return (Estimates, (self.theta_hat, self.tau_d_hat))

    @classmethod
    def zero(cls) -> Estimates:
        """Theta_hat = 0 and tau_d_hat = 0."""
        return cls(np.zeros(12), np.zeros(6))

    @classmethod
    def _trusted(cls, theta_hat: Vec, tau_d_hat: Vec6) -> Estimates:
        """Wrap fresh, already valid arrays without copying (the fast path of ``step``)."""
        obj = object.__new__(cls)
        theta_hat.setflags(write=False)
        tau_d_hat.setflags(write=False)
        object.__setattr__(obj, "theta_hat", theta_hat)
        object.__setattr__(obj, "tau_d_hat", tau_d_hat)
        return obj


@dataclass(frozen=True, eq=False, slots=True)
class Diagnostics:
    """What one ``step`` computed besides tau (named signals, python-control style).

    Attributes:
        z1: (6,) [p - p_d (NED, m); 2 eps_e (rad for small errors)].
        z2: (6,) nu - alpha, body frame, m/s and rad/s.
        alpha: (6,) virtual control -J_e^-1 K1 z1, body frame, m/s and rad/s.
        alpha_dot: (6,) its time derivative along the motion, m/s^2 and rad/s^2.
        V1: 1/2 z1^T z1.
        V2: 1/2 z2^T M z2, J.
        V: V1 + V2 (the estimate terms V_Theta, V_d need the unknown Theta*, tau_d*).
        eta_e: scalar part of the error quaternion, in [0, 1]; 1 at the goal attitude.
        tau_unsaturated: (6,) the law's wrench before saturation, N and N m.
        saturated: (6,) bool, axis i was clipped to [tau_min_i, tau_max_i].
        projected: the projection moved at least one estimate back into its bounds.
        adaptation_frozen: (6,) bool, Theta_hat[2i:2i+2] and tau_d_hat[i] were held this step.
        singular: near-singular J_e (eta_e < eta_e_min): the singularity bound acted and
            J_e^-1 used eta_e_min in place of eta_e.
    """

    z1: Vec6
    z2: Vec6
    alpha: Vec6
    alpha_dot: Vec6
    V1: float
    V2: float
    V: float
    eta_e: float
    tau_unsaturated: Vec6
    saturated: npt.NDArray[np.bool_]
    projected: bool
    adaptation_frozen: npt.NDArray[np.bool_]
    singular: bool


_NO_FLAGS = np.zeros(6, dtype=np.bool_)
_NO_FLAGS.setflags(write=False)


def step(
    config: ControllerConfig,
    estimates: Estimates,
    eta: npt.ArrayLike,
    nu: npt.ArrayLike,
    eta_d: npt.ArrayLike,
    dt: float,
) -> tuple[Vec6, Estimates, Diagnostics]:
    """One control step: the wrench for this state and the estimates after dt.

    Args:
        config: gains, M and guards.
        estimates: Theta_hat and tau_d_hat before this step.
        eta: (7,) [x, y, z (NED, m), qw, qx, qy, qz (body to NED)]; a near-unit quaternion is
            normalised, one further than ``QUAT_NORM_TOLERANCE`` from unit norm is rejected.
        nu: (6,) [u, v, w (m/s), p, q, r (rad/s)], body frame.
        eta_d: (7,) the desired pose, same layout as eta (constant set-point, seed A.4).
        dt: the time step the estimates are integrated over, s; finite and > 0.

    Returns:
        tau: (6,) body-frame wrench [X, Y, Z, K, M, N], N and N m (a new array).
        new_estimates: a new Estimates after the forward-Euler update.
        diagnostics: the named signals of this step.

    Raises:
        ValueError: naming the argument for a wrong shape, a non-finite number, a zero or far
            from unit quaternion, or a dt that is not finite and > 0.
    """
    pose = _pose(eta, "eta")
    pose_d = _pose(eta_d, "eta_d")
    vel = _floats(nu, 6, "nu")
    h = _time_step(dt)
    if not isinstance(estimates, Estimates):
        msg = f"estimates: expected an Estimates, got {type(estimates).__name__}"
        raise TypeError(msg)
    return _law(config, estimates, pose, vel, pose_d, h)


# --- validation (cheap: one asarray, one tolist, one sum per argument) -------------------------


def _floats(x: object, n: int, name: str) -> list[float]:
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        msg = f"{name}: expected {n} numbers, got {type(x).__name__} {x!r:.80}"
        raise ValueError(msg) from None
    if arr.shape != (n,):
        msg = f"{name}: expected shape ({n},), got {arr.shape}"
        raise ValueError(msg)
    values: list[float] = arr.tolist()
    if not math.isfinite(sum(values)):
        as_vector(arr, n, name)  # raises naming the bad entries; passes if only the sum overflowed
    return values


def _pose(x: object, name: str) -> list[float]:
    v = _floats(x, 7, name)
    qw, qx, qy, qz = v[3], v[4], v[5], v[6]
    norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
        check_unit_quaternion(np.array(v[3:]), f"{name}[3:7] (quaternion)")  # raises
    return [v[0], v[1], v[2], qw / norm, qx / norm, qy / norm, qz / norm]


def _time_step(dt: object) -> float:
    if type(dt) is float and 0.0 < dt < math.inf:
        return dt
    if isinstance(dt, bool) or not isinstance(dt, int | float | np.integer | np.floating):
        msg = f"dt: expected a finite time step > 0 s, got {type(dt).__name__} {dt!r:.40}"
        raise ValueError(msg)
    h = float(dt)
    if not (h > 0.0 and math.isfinite(h)):
        msg = f"dt: expected a finite time step > 0 s, got {h!r}"
        raise ValueError(msg)
    return h


# --- the law on Python floats ------------------------------------------------------------------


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


def _law(
    config: ControllerConfig,
    estimates: Estimates,
    pose: list[float],
    vel: list[float],
    pose_d: list[float],
    h: float,
) -> tuple[Vec6, Estimates, Diagnostics]:
    (M_sparse, K1, K2, gamma_theta, gamma_d, tau_min, tau_max, theta_box, tau_d_max,
     freeze, eta_e_min) = config._fast  # fmt: skip
    x, y, z, qw, qx, qy, qz = pose
    xd, yd, zd, dw, dx, dy, dz = pose_d
    u, v, w, p, q, r = vel

    # dq = q_d* x q (Hamilton product, Fossen 2021 Eq. 2.57), normalised, eta_e >= 0.
    ew = dw * qw + dx * qx + dy * qy + dz * qz
    ex = dw * qx - dx * qw - dy * qz + dz * qy
    ey = dw * qy + dx * qz - dy * qw - dz * qx
    ez = dw * qz - dx * qy + dy * qx - dz * qw
    s = _shortest_sign(ew, ex, ey, ez) * math.sqrt(ew * ew + ex * ex + ey * ey + ez * ez)
    ew, ex, ey, ez = ew / s + 0.0, ex / s, ey / s, ez / s  # + 0.0 turns -0.0 into 0.0

    # R(q), body to NED (Fossen 2021 Eq. 2.72).
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r01 = 2.0 * (qx * qy - qz * qw)
    r02 = 2.0 * (qx * qz + qy * qw)
    r10 = 2.0 * (qx * qy + qz * qw)
    r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
    r12 = 2.0 * (qy * qz - qx * qw)
    r20 = 2.0 * (qx * qz - qy * qw)
    r21 = 2.0 * (qy * qz + qx * qw)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)

    # z1 = [p - p_d; 2 eps_e] (seed, step 1).
    z1_0, z1_1, z1_2 = x - xd, y - yd, z - zd
    z1_3, z1_4, z1_5 = 2.0 * ex, 2.0 * ey, 2.0 * ez
    k0, k1, k2, k3, k4, k5 = K1

    # T_b^-1 = (a^2 I + e e^T - a S(e)) / (a (a^2 + e^T e)) is the exact inverse of a I + S(e);
    # a = eta_e gives T_e^-1 (unit dq), a = eta_e_min the bounded one near 180 deg.
    # Below, T_b^-1 x is written out as c (aa x + e (e.x) - a (e x x)).
    singular = ew < eta_e_min
    a = eta_e_min if singular else ew
    aa = a * a
    c = 1.0 / (a * (aa + ex * ex + ey * ey + ez * ez))

    # g = J_e^-1 K1 z1 = -alpha (seed, virtual control), R^-1 = R^T.
    x0, x1, x2 = k0 * z1_0, k1 * z1_1, k2 * z1_2
    gv0 = r00 * x0 + r10 * x1 + r20 * x2
    gv1 = r01 * x0 + r11 * x1 + r21 * x2
    gv2 = r02 * x0 + r12 * x1 + r22 * x2
    x0, x1, x2 = k3 * z1_3, k4 * z1_4, k5 * z1_5
    d = ex * x0 + ey * x1 + ez * x2
    gw0 = c * (aa * x0 + ex * d - a * (ey * x2 - ez * x1))
    gw1 = c * (aa * x1 + ey * d - a * (ez * x0 - ex * x2))
    gw2 = c * (aa * x2 + ez * d - a * (ex * x1 - ey * x0))

    # T_e omega and eps_e^T omega (true eta_e: these are kinematics, not an inverse).
    tw0 = ew * p + ey * r - ez * q
    tw1 = ew * q + ez * p - ex * r
    tw2 = ew * r + ex * q - ey * p
    e_omega = ex * p + ey * q + ez * r

    # alpha_dot = J^-1 Jdot_e g - J^-1 K1 J_e nu (seed). Position block:
    # R^T R S(omega) g_v - R^T K1 R v = omega x g_v - R^T K1 R v. Attitude block (T^-1 is linear):
    # T^-1 (1/2 (S(T_e omega) - (eps_e^T omega) I) g_w - K1 T_e omega).
    x0 = 0.5 * ((tw1 * gw2 - tw2 * gw1) - e_omega * gw0) - k3 * tw0
    x1 = 0.5 * ((tw2 * gw0 - tw0 * gw2) - e_omega * gw1) - k4 * tw1
    x2 = 0.5 * ((tw0 * gw1 - tw1 * gw0) - e_omega * gw2) - k5 * tw2
    d = ex * x0 + ey * x1 + ez * x2
    ad3 = c * (aa * x0 + ex * d - a * (ey * x2 - ez * x1))
    ad4 = c * (aa * x1 + ey * d - a * (ez * x0 - ex * x2))
    ad5 = c * (aa * x2 + ez * d - a * (ex * x1 - ey * x0))
    x0 = k0 * (r00 * u + r01 * v + r02 * w)
    x1 = k1 * (r10 * u + r11 * v + r12 * w)
    x2 = k2 * (r20 * u + r21 * v + r22 * w)
    ad0 = (q * gv2 - r * gv1) - (r00 * x0 + r10 * x1 + r20 * x2)
    ad1 = (r * gv0 - p * gv2) - (r01 * x0 + r11 * x1 + r21 * x2)
    ad2 = (p * gv1 - q * gv0) - (r02 * x0 + r12 * x1 + r22 * x2)

    # z2 = nu - alpha (seed, step 2).
    z2_0, z2_1, z2_2, z2_3, z2_4, z2_5 = u + gv0, v + gv1, w + gv2, p + gw0, q + gw1, r + gw2

    # M alpha_dot, M nu, M z2: float products over M's nonzeros (diagonal plus, for r_g != 0, the
    # few m S(r_g) entries), or one numpy product for a dense M (stored exactly symmetric, so
    # row @ M = (M row)^T).
    alpha_dot = (ad0, ad1, ad2, ad3, ad4, ad5)
    z2 = (z2_0, z2_1, z2_2, z2_3, z2_4, z2_5)
    if M_sparse is None:
        M_ad, M_nu, M_z2 = (np.array((alpha_dot, vel, z2)) @ config.M).tolist()
    else:
        M_diag, M_off = M_sparse
        M_ad = [m * x for m, x in zip(M_diag, alpha_dot, strict=False)]
        M_nu = [m * x for m, x in zip(M_diag, vel, strict=False)]
        M_z2 = [m * x for m, x in zip(M_diag, z2, strict=False)]
        for i, j, m in M_off:
            M_ad[i] += m * alpha_dot[j]
            M_nu[i] += m * vel[j]
            M_z2[i] += m * z2[j]
    Ma0, Ma1, Ma2, Ma3, Ma4, Ma5 = M_ad
    a0, a1, a2, b0, b1, b2 = M_nu
    V2 = 0.5 * (z2_0 * M_z2[0] + z2_1 * M_z2[1] + z2_2 * M_z2[2]
                + z2_3 * M_z2[3] + z2_4 * M_z2[4] + z2_5 * M_z2[5])  # fmt: skip

    # tau = -J_e^T z1 - K2 z2 + M alpha_dot + C(nu) nu - Y(nu) Theta_hat - tau_d_hat (seed), with
    # -J_e^T z1 = [-R^T (p - p_d); -T_e^T 2 eps_e = -2 eta_e eps_e] (S(eps_e) eps_e = 0),
    # C(nu) nu = [nu2 x a; nu1 x a + nu2 x b], [a; b] = M nu (Fossen 2021 Thm 3.2), and
    # -Y(nu) Theta_hat = (d_lin_i + d_quad_i |nu_i|) nu_i.
    th = estimates.theta_hat.tolist()
    t0, t1, t2, t3, t4, t5 = estimates.tau_d_hat.tolist()
    c0, c1, c2, c3, c4, c5 = K2
    tau_u = [
        -(r00 * z1_0 + r10 * z1_1 + r20 * z1_2) - c0 * z2_0 + Ma0 + (q * a2 - r * a1)
        + (th[0] + th[1] * abs(u)) * u - t0,
        -(r01 * z1_0 + r11 * z1_1 + r21 * z1_2) - c1 * z2_1 + Ma1 + (r * a0 - p * a2)
        + (th[2] + th[3] * abs(v)) * v - t1,
        -(r02 * z1_0 + r12 * z1_1 + r22 * z1_2) - c2 * z2_2 + Ma2 + (p * a1 - q * a0)
        + (th[4] + th[5] * abs(w)) * w - t2,
        -ew * z1_3 - c3 * z2_3 + Ma3 + ((v * a2 - w * a1) + (q * b2 - r * b1))
        + (th[6] + th[7] * abs(p)) * p - t3,
        -ew * z1_4 - c4 * z2_4 + Ma4 + ((w * a0 - u * a2) + (r * b0 - p * b2))
        + (th[8] + th[9] * abs(q)) * q - t4,
        -ew * z1_5 - c5 * z2_5 + Ma5 + ((u * a1 - v * a0) + (p * b1 - q * b0))
        + (th[10] + th[11] * abs(r)) * r - t5,
    ]  # fmt: skip

    saturated: list[bool] | None = None
    if tau_min is None or tau_max is None:
        tau = tau_u
    else:
        tau = [hi if t > hi else (lo if t < lo else t)
               for t, lo, hi in zip(tau_u, tau_min, tau_max, strict=False)]  # fmt: skip
        saturated = [t != s for t, s in zip(tau_u, tau, strict=False)]
    frozen = saturated if freeze else None

    # Forward Euler: Theta_hat += dt Gamma_theta Y(nu)^T z2, tau_d_hat += dt Gamma_d z2, where
    # (Y^T z2)[2i] = -nu_i z2_i and (Y^T z2)[2i+1] = -|nu_i| nu_i z2_i.
    theta_new = th.copy()
    tau_d_new = [t0, t1, t2, t3, t4, t5]
    for i in range(6):
        if frozen is not None and frozen[i]:
            continue
        n = vel[i]
        hz = h * z2[i]
        theta_new[2 * i] -= gamma_theta[2 * i] * n * hz
        theta_new[2 * i + 1] -= gamma_theta[2 * i + 1] * abs(n) * n * hz
        tau_d_new[i] += gamma_d[i] * hz

    # Box projection of the updated estimates (for diagonal Gammas, clipping is the projection).
    projected = False
    if theta_box is not None:
        clipped = [lo if t < lo else (hi if t > hi else t)
                   for t, lo, hi in zip(theta_new, *theta_box, strict=False)]  # fmt: skip
        projected = clipped != theta_new
        theta_new = clipped
    if tau_d_max is not None:
        clipped = [m if t > m else (-m if t < -m else t)
                   for t, m in zip(tau_d_new, tau_d_max, strict=False)]  # fmt: skip
        projected = projected or clipped != tau_d_new
        tau_d_new = clipped

    V1 = 0.5 * (z1_0 * z1_0 + z1_1 * z1_1 + z1_2 * z1_2
                + z1_3 * z1_3 + z1_4 * z1_4 + z1_5 * z1_5)  # fmt: skip
    diagnostics = Diagnostics(
        z1=np.array((z1_0, z1_1, z1_2, z1_3, z1_4, z1_5)),
        z2=np.array(z2),
        alpha=np.array((-gv0, -gv1, -gv2, -gw0, -gw1, -gw2)),
        alpha_dot=np.array(alpha_dot),
        V1=V1,
        V2=V2,
        V=V1 + V2,
        eta_e=ew,
        tau_unsaturated=np.array(tau_u),
        saturated=_NO_FLAGS if saturated is None else np.array(saturated),
        projected=projected,
        adaptation_frozen=_NO_FLAGS if frozen is None else np.array(frozen),
        singular=singular,
    )
    new_estimates = Estimates._trusted(np.array(theta_new), np.array(tau_d_new))
    return np.array(tau), new_estimates, diagnostics


# --- the same formulas as numpy matrices (for tests, tools and readers) ------------------------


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
    """J_e = blockdiag(R(q), eta_e I + S(eps_e)) (seed, A*): z1_dot = J_e nu. (6, 6)."""
    qa = check_unit_quaternion(as_vector(q, 4, "q"), "q")
    dq = error_quaternion(qa, q_d)
    J = np.zeros((6, 6))
    J[:3, :3] = rotation_matrix(qa)
    J[3:, 3:] = dq[0] * np.eye(3) + skew(dq[1:])
    return J


def error_jacobian_dot(q: npt.ArrayLike, q_d: npt.ArrayLike, omega: npt.ArrayLike) -> Mat6:
    """Jdot_e = blockdiag(R S(omega), 1/2 (S(T_e omega) - (eps_e^T omega) I)) (seed). (6, 6).

    omega: (3,) body-frame angular velocity [p, q, r], rad/s; q_d constant (seed A.4).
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
