"""Adaptive backstepping quaternion DP control law: one pure step (all equations).

Model the law assumes (docs/control-law.md, (A*) and (B*)): eta_dot = J_e(eta) nu and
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
(``physics.kinetics``). The original C++ implementation's C(nu) is rigid-body only, drops the
m w x v term and flips the gyroscopic sign; ours follows Fossen, which is what makes
nu^T C(nu) nu = 0 and the Lyapunov argument of docs/control-law.md hold.

Practical guards, each off unless configured (``ControllerConfig``): per-axis saturation of tau,
a box projection of the estimates, and a per-axis freeze of adaptation while that axis saturates
(Theta_hat[2i:2i+2] and tau_d_hat[i]). With none configured, ``step`` is the bare law.

The one guard always in force is the singularity bound: near a 180 deg attitude error eta_e -> 0
and J_e^-1 blows up, so every J_e^-1 uses T_b = max(eta_e, eta_e_min) I + S(eps_e) instead of T_e
(its exact inverse, so above the bound nothing changes; the default 0.05 acts only beyond
174.3 deg). ``Diagnostics.singular`` says when it acted. At exactly 180 deg both
directions are shortest; the tie is broken so that q_d and -q_d still give the same tau.

Implementation: the public ``step`` validates its inputs once and then runs the law compiled
(``dp_service.kernel``, numba; the same float operations in the same order, written out with
the block structure: R^-1 = R^T, T^-1 in closed form); ``step_values`` is that path for callers
that already hold checked floats, and ``law_outputs`` the kernel's whole output array for the
controller loop (``dp_service.loop``, which dp-service and replay run). ``dp_service.reference``
states the same law as plain numpy matrices; the kernel is its transcription, and the tests hold
the two equal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from dp_service import kernel
from dp_service.config import ControllerConfig
from interfaces.arrays import Vec, Vec6, as_vector
from interfaces.validation import QUAT_NORM_TOLERANCE
from physics.quaternion import check_unit_quaternion

__all__ = [
    "ControllerConfig",
    "Diagnostics",
    "Estimates",
    "diagnostics",
    "step",
    "step_values",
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
        eta_d: (7,) the desired pose, same layout as eta (constant set-point,
            docs/control-law.md A.4).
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
    tau, theta_new, tau_d_new, raw = _law(
        config, estimates.theta_hat.tolist(), estimates.tau_d_hat.tolist(), pose, vel, pose_d, h
    )
    new_estimates = Estimates._trusted(np.array(theta_new), np.array(tau_d_new))
    return np.array(tau), new_estimates, diagnostics(raw)


RawDiagnostics = tuple[list[float], bool, bool]
"""What ``step_values`` computed besides tau: the kernel's output (``kernel``'s names say where
each signal is) and whether tau limits and the freeze are configured; ``diagnostics`` names it."""


def step_values(
    config: ControllerConfig,
    theta_hat: list[float],
    tau_d_hat: list[float],
    eta: list[float],
    nu: list[float],
    eta_d: list[float],
    dt: float,
) -> tuple[list[float], list[float], list[float], RawDiagnostics]:
    """``step`` on plain floats the caller has checked: the services' and replay's hot path.

    The same law, bit for bit, without the input checks and without building arrays: eta and
    eta_d are 7 finite floats with a quaternion within ``QUAT_NORM_TOLERANCE`` of unit norm
    (normalised here, as ``step`` does), nu 6 finite floats, dt finite and > 0, theta_hat 12
    and tau_d_hat 6 finite floats (what a decoder or an earlier ``step_values`` returns).

    Returns:
        (tau, theta_hat_new, tau_d_hat_new, raw): new lists of 6, 12 and 6 floats, and the
        diagnostics as plain values (``diagnostics(raw)`` makes the named ``Diagnostics``).
    """
    return _law(config, theta_hat, tau_d_hat, _normalised(eta), nu, _normalised(eta_d), dt)


def diagnostics(raw: RawDiagnostics) -> Diagnostics:
    """The named Diagnostics of ``step_values``'s raw output (new arrays)."""
    o, limits, freeze = raw
    V1, V2 = o[kernel.V1], o[kernel.V2]
    return Diagnostics(
        z1=np.array(o[kernel.Z1]),
        z2=np.array(o[kernel.Z2]),
        alpha=np.array(o[kernel.ALPHA]),
        alpha_dot=np.array(o[kernel.ALPHA_DOT]),
        V1=V1,
        V2=V2,
        V=V1 + V2,
        eta_e=o[kernel.ETA_E],
        tau_unsaturated=np.array(o[kernel.TAU_U]),
        saturated=np.array(o[kernel.SATURATED], dtype=np.bool_) if limits else _NO_FLAGS,
        projected=o[kernel.PROJECTED] != 0.0,
        adaptation_frozen=np.array(o[kernel.FROZEN], dtype=np.bool_) if freeze else _NO_FLAGS,
        singular=o[kernel.SINGULAR] != 0.0,
    )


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


def _normalised(v: list[float]) -> list[float]:
    """A checked pose with its quaternion divided by its norm, as ``_pose`` returns it."""
    x, y, z, qw, qx, qy, qz = v
    norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    return [x, y, z, qw / norm, qx / norm, qy / norm, qz / norm]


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


def _law(
    config: ControllerConfig,
    th: list[float],
    tau_d_hat: list[float],
    pose: list[float],
    vel: list[float],
    pose_d: list[float],
    h: float,
) -> tuple[list[float], list[float], list[float], RawDiagnostics]:
    """The law on checked floats (unit quaternions): the compiled ``kernel.law``, named."""
    o: list[float] = law_outputs(config, th + tau_d_hat, pose, vel, pose_d, h).tolist()
    return (o[kernel.TAU], o[kernel.THETA], o[kernel.TAU_D],
            (o, config.tau_min is not None, config.freeze_on_saturation))  # fmt: skip


def law_outputs(config: ControllerConfig, estimates: list[float], pose: list[float],
                vel: list[float], pose_d: list[float], h: float) -> Vec:  # fmt: skip
    """``kernel.law``'s output array (layout in ``dp_service.kernel``) on checked floats:
    estimates = Theta_hat (12) + tau_d_hat (6), pose and pose_d with unit quaternions, h > 0."""
    P, off = config._kernel
    out: Vec = kernel.law(P, off, np.array(estimates + pose + vel + pose_d), h)
    return out
