"""The simulated vehicle: a pure 6-DOF underwater-vehicle model x_dot = f(x, tau) (Fossen 2021).

State x (13,) = [p_n (3), q (4), nu (6)]:
    p_n  NED position of the CO, m;
    q    body-to-NED unit quaternion q_b^n, scalar first [eta, eps1, eps2, eps3];
    nu   body-frame velocity [u, v, w, p, q, r], m/s and rad/s.
tau (6,) is the body-frame wrench [X, Y, Z, K, M, N], N and N m. The ocean current is a constant,
irrotational velocity v_c^n (3,) of the water in NED, m/s.

Kinetics, in the relative-velocity form of Fossen 2021, Ch. 10 (ocean currents):

    M_rb nu_dot + C_rb(nu) nu + M_a nu_r_dot + C_a(nu_r) nu_r + D(nu_r) nu_r + g(q) = tau

with nu_r = nu - nu_c, nu_c = [R(q)^T v_c^n; 0]. For a constant current in NED its body-frame
components still change as the vehicle turns: nu_c_dot = [-S(omega) v_c^b; 0], so
nu_r_dot = nu_dot - nu_c_dot and, with M = M_rb + M_a,

    M nu_dot = tau - C_rb(nu) nu - C_a(nu_r) nu_r - D(nu_r) nu_r - g(q) + M_a nu_c_dot.

Why this form and not "M nu_r_dot + C_rb(nu) nu + ...": the two differ by
M_rb nu_c_dot. Newton-Euler for the rigid body is written in the absolute velocity nu
(M_rb nu_dot + C_rb(nu) nu) and only the hydrodynamic terms see the water's motion (nu_r), so the
form above is the physical one. For a constant irrotational current it equals
M nu_r_dot + C(nu_r) nu_r + D(nu_r) nu_r + g(q) = tau with C = C_rb + C_a (Fossen's property for
irrotational constant currents: M_rb nu_dot + C_rb(nu) nu = M_rb nu_r_dot + C_rb(nu_r) nu_r);
that mixture of C_rb(nu) nu with M_rb nu_r_dot adds a spurious force M_rb nu_c_dot whenever
the vehicle turns in a current. Without current, or without rotation, all three forms agree.

Kinematics (Fossen 2021, Ch. 2): p_n_dot = R(q) v, q_dot = 1/2 q (x) [0, omega].

C_rb and C_a come from M_rb and M_a by Fossen 2021, Thm 3.2; D(nu_r) nu_r = D_lin nu_r +
D_quad |nu_r| nu_r (diagonal); g(q) is Fossen 2021, Eq. 4.6 written with R(q), never with Euler
angles. Nothing here integrates, reads a clock, does I/O or mutates an argument.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from interfaces.arrays import Mat6, Vec, Vec3, Vec6, as_vector
from physics.kinetics import coriolis_matrix
from physics.quaternion import check_unit_quaternion, quat_multiply, rotation_matrix
from physics.vehicle import VehicleParams
from plant_service import kernel

__all__ = [
    "NU",
    "P_N",
    "STATE_SIZE",
    "PlantModel",
    "Q",
    "added_mass_coriolis",
    "current_in_body",
    "damping",
    "derivative",
    "kinetic_energy",
    "plant_model",
    "quaternion_rate",
    "restoring_forces",
    "rigid_body_coriolis",
    "split_state",
    "state_vector",
]

STATE_SIZE = 13
"""Length of the plant state x = [p_n, q, nu]."""
P_N = slice(0, 3)
"""x[P_N]: NED position of the CO, m."""
Q = slice(3, 7)
"""x[Q]: body-to-NED unit quaternion, scalar first."""
NU = slice(7, 13)
"""x[NU]: body-frame velocity [u, v, w, p, q, r], m/s and rad/s."""


@dataclass(frozen=True, slots=True, eq=False)
class PlantModel:
    """The constant part of the model, computed once from a VehicleParams.

    Build one with ``plant_model(params)`` (cached per params object) or ``PlantModel(params)``.

    Attributes:
        params: the vehicle.
        M: M = M_rb + M_a, 6x6, symmetrised (kg, kg m, kg m^2).
        M_inv: M^-1, 6x6.
        kernel_constants: M_rb, M_a, M^-1, D_lin, D_quad, W - B, W r_g - B r_b flattened
            for ``plant_service.kernel`` (read-only).
    """

    params: VehicleParams
    M: Mat6 = field(init=False, repr=False)
    M_inv: Mat6 = field(init=False, repr=False)
    kernel_constants: Vec = field(init=False, repr=False)

    def __post_init__(self) -> None:
        p = self.params
        if not isinstance(p, VehicleParams):
            msg = f"params: expected a VehicleParams, got {type(p).__name__}"
            raise ValueError(msg)
        M_rb = 0.5 * (p.M_rb + p.M_rb.T)
        M_a = 0.5 * (p.M_a + p.M_a.T)
        M = M_rb + M_a
        M_inv = np.linalg.inv(M)
        M_inv = 0.5 * (M_inv + M_inv.T)
        for a in (M, M_inv):
            a.setflags(write=False)
        object.__setattr__(self, "M", M)
        object.__setattr__(self, "M_inv", M_inv)
        # The compiled kernel's constants (plant_service.kernel: its layout).
        K = np.concatenate([M_rb.ravel(), M_a.ravel(), M_inv.ravel(), p.D_lin, p.D_quad,
                            [p.W - p.B], p.W * p.r_g - p.B * p.r_b]).astype(np.float64)  # fmt: skip
        if K.shape != (kernel.K_SIZE,):
            msg = f"kernel constants: expected {kernel.K_SIZE} values, got {K.shape}"
            raise AssertionError(msg)
        K.setflags(write=False)
        object.__setattr__(self, "kernel_constants", K)

    def derivative_unchecked(
        self, s: list[float], tau: tuple[float, ...], v_c_n: tuple[float, ...]
    ) -> list[float]:
        """x_dot on plain floats, unchecked (as ``derivative``; the compiled kernel).

        Args:
            s: the 13 state values [p_n, q, nu] (q need not be exactly unit).
            tau: the 6 body-frame wrench values, N and N m.
            v_c_n: the 3 NED current components, m/s.

        Returns:
            A new list of 13 floats, x_dot.
        """
        out: list[float] = kernel.derivative(
            np.array(s, dtype=np.float64), np.array(tau, dtype=np.float64),
            np.array(v_c_n, dtype=np.float64), self.kernel_constants,
        ).tolist()  # fmt: skip
        return out


class _ByIdentity:
    """Cache key for an unhashable object (VehicleParams holds arrays): equal only to itself."""

    __slots__ = ("obj",)

    def __init__(self, obj: VehicleParams) -> None:
        self.obj = obj

    def __hash__(self) -> int:
        return id(self.obj)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _ByIdentity) and other.obj is self.obj


@functools.lru_cache(maxsize=32)
def _cached_model(key: _ByIdentity) -> PlantModel:
    # The key holds a reference to params, so its id cannot be reused while cached.
    return PlantModel(key.obj)


def plant_model(params: VehicleParams | PlantModel) -> PlantModel:
    """The PlantModel of ``params``: built once per params object and cached (a PlantModel passes).

    Raises:
        ValueError: if ``params`` is neither a VehicleParams nor a PlantModel.
    """
    if isinstance(params, PlantModel):
        return params
    if not isinstance(params, VehicleParams):
        msg = f"params: expected a VehicleParams or PlantModel, got {type(params).__name__}"
        raise ValueError(msg)
    return _cached_model(_ByIdentity(params))


def _vehicle(params: VehicleParams | PlantModel) -> VehicleParams:
    if isinstance(params, PlantModel):
        return params.params
    if not isinstance(params, VehicleParams):
        msg = f"params: expected a VehicleParams or PlantModel, got {type(params).__name__}"
        raise ValueError(msg)
    return params


def _unit_q(q: object, name: str) -> Vec:
    """q as a (4,) vector, checked (not normalised): within QUAT_NORM_TOLERANCE of unit norm."""
    arr = as_vector(q, 4, name)
    check_unit_quaternion(arr, name)
    return arr


def state_vector(p_n: npt.ArrayLike, q: npt.ArrayLike, nu: npt.ArrayLike) -> Vec:
    """Build the state x (13,) from p_n (3,) NED m, q (4,) unit body-to-NED, nu (6,) body frame.

    q is normalised. Raises ValueError naming ``p_n``, ``q`` or ``nu`` on a wrong shape, a
    non-finite value or a quaternion far from unit norm.
    """
    x = np.empty(STATE_SIZE)
    x[P_N] = as_vector(p_n, 3, "p_n")
    x[Q] = check_unit_quaternion(as_vector(q, 4, "q"), "q")
    x[NU] = as_vector(nu, 6, "nu")
    return x


def split_state(x: npt.ArrayLike) -> tuple[Vec3, Vec, Vec6]:
    """(p_n (3,), q (4,), nu (6,)) as new arrays from a state x (13,); ValueError naming ``x``."""
    arr = as_vector(x, STATE_SIZE, "x")
    return arr[P_N].copy(), arr[Q].copy(), arr[NU].copy()


def quaternion_rate(q: npt.ArrayLike, omega: npt.ArrayLike) -> Vec:
    """q_dot = 1/2 q (x) [0, omega] (4,), for body-to-NED q (4,) and body rate omega (3,) rad/s.

    Fossen 2021, Ch. 2 (unit quaternion kinematics, q_dot = T_q(q) omega).
    """
    qq = _unit_q(q, "q")
    w = as_vector(omega, 3, "omega")
    return 0.5 * quat_multiply(qq, np.array([0.0, w[0], w[1], w[2]]))


def current_in_body(q: npt.ArrayLike, current: npt.ArrayLike) -> Vec3:
    """v_c^b = R(q)^T v_c^n (3,), m/s: the NED current ``current`` (3,) seen in the body frame."""
    qq = _unit_q(q, "q")
    v_c_n = as_vector(current, 3, "current")
    return rotation_matrix(qq).T @ v_c_n


def restoring_forces(q: npt.ArrayLike, params: VehicleParams | PlantModel) -> Vec6:
    """Restoring wrench g(q) (6,), body frame, N and N m, as it enters M nu_dot + ... + g(q) = tau.

    Fossen 2021, Eq. 4.6 with R(q) instead of Euler angles: f_g^b = R^T [0, 0, W],
    f_b^b = -R^T [0, 0, B], g(q) = -[f_g^b + f_b^b; r_g x f_g^b + r_b x f_b^b].
    """
    qq = _unit_q(q, "q")
    pv = _vehicle(params)
    R = rotation_matrix(qq)
    f_g = R.T @ np.array([0.0, 0.0, pv.W])
    f_b = -(R.T @ np.array([0.0, 0.0, pv.B]))
    g = np.empty(6)
    g[:3] = -(f_g + f_b)
    g[3:] = -(np.cross(pv.r_g, f_g) + np.cross(pv.r_b, f_b))
    return g


def damping(nu_r: npt.ArrayLike, params: VehicleParams | PlantModel) -> Vec6:
    """D(nu_r) nu_r = D_lin nu_r + D_quad |nu_r| nu_r (6,), N and N m; nu_r (6,) body frame.

    Positive coefficients, so the term opposes the relative motion on the left-hand side.
    """
    n = as_vector(nu_r, 6, "nu_r")
    pv = _vehicle(params)
    return (pv.D_lin + pv.D_quad * np.abs(n)) * n


def rigid_body_coriolis(nu: npt.ArrayLike, params: VehicleParams | PlantModel) -> Mat6:
    """C_rb(nu) (6x6) from M_rb by Fossen 2021, Thm 3.2; skew-symmetric. nu (6,) body frame."""
    return coriolis_matrix(_vehicle(params).M_rb, as_vector(nu, 6, "nu"))


def added_mass_coriolis(nu_r: npt.ArrayLike, params: VehicleParams | PlantModel) -> Mat6:
    """C_a(nu_r) (6x6) from M_a by Fossen 2021, Thm 3.2; skew-symmetric. nu_r (6,) body frame."""
    return coriolis_matrix(_vehicle(params).M_a, as_vector(nu_r, 6, "nu_r"))


def kinetic_energy(nu: npt.ArrayLike, params: VehicleParams | PlantModel) -> float:
    """1/2 nu^T M nu, J, with M = M_rb + M_a and nu (6,) body frame (rigid body plus added mass)."""
    n = as_vector(nu, 6, "nu")
    return 0.5 * float(n @ plant_model(params).M @ n)


def derivative(
    x: npt.ArrayLike,
    tau: npt.ArrayLike,
    params: VehicleParams | PlantModel,
    current: npt.ArrayLike,
) -> Vec:
    """x_dot (13,) = [p_n_dot, q_dot, nu_dot] of the 6-DOF model in the module docstring.

    Args:
        x: state [p_n (NED, m), q (unit, body to NED), nu (body, m/s, rad/s)], (13,).
        tau: body-frame wrench [X, Y, Z, K, M, N], N and N m, (6,).
        params: the vehicle (a VehicleParams, whose PlantModel is cached, or a PlantModel).
        current: constant irrotational ocean current v_c^n, NED, m/s, (3,); zeros for none.

    Returns:
        A new (13,) array. q is used as given (checked, not normalised), so finite differences
        of this function are consistent; the integrator normalises q after every step.

    Raises:
        ValueError: naming ``x``, ``tau``, ``current`` or ``params`` on a wrong shape or type, a
            non-finite value, or a quaternion x[3:7] far from unit norm.
    """
    s = as_vector(x, STATE_SIZE, "x")
    check_unit_quaternion(s[Q], "x[3:7] (q)")
    t = as_vector(tau, 6, "tau")
    c = as_vector(current, 3, "current")
    model = plant_model(params)
    out = model.derivative_unchecked(s.tolist(), tuple(t.tolist()), tuple(c.tolist()))
    return np.array(out)
