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

Why this form and not the issue's "M nu_r_dot + C_rb(nu) nu + ...": the two differ by
M_rb nu_c_dot. Newton-Euler for the rigid body is written in the absolute velocity nu
(M_rb nu_dot + C_rb(nu) nu) and only the hydrodynamic terms see the water's motion (nu_r), so the
form above is the physical one. For a constant irrotational current it equals
M nu_r_dot + C(nu_r) nu_r + D(nu_r) nu_r + g(q) = tau with C = C_rb + C_a (Fossen's property for
irrotational constant currents: M_rb nu_dot + C_rb(nu) nu = M_rb nu_r_dot + C_rb(nu_r) nu_r);
the issue's mixture of C_rb(nu) nu with M_rb nu_r_dot adds a spurious force M_rb nu_c_dot whenever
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
from interfaces.kinetics import coriolis_matrix
from interfaces.quaternion import check_unit_quaternion, quat_multiply, rotation_matrix
from interfaces.vehicle import VehicleParams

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

_Row3 = tuple[float, float, float]
_Row6 = tuple[float, float, float, float, float, float]
_Mat6T = tuple[_Row6, _Row6, _Row6, _Row6, _Row6, _Row6]
_Mat63T = tuple[_Row3, _Row3, _Row3, _Row3, _Row3, _Row3]
# M_rb, M_a, M_a[:, :3], M^-1, D_lin, D_quad, W - B, W r_g - B r_b
_Consts = tuple[_Mat6T, _Mat6T, _Mat63T, _Mat6T, _Row6, _Row6, float, _Row3]


def _rows(A: npt.NDArray[np.float64]) -> _Mat6T:
    return tuple(tuple(float(a) for a in row) for row in A)  # type: ignore[return-value]


def _floats3(v: npt.NDArray[np.float64]) -> _Row3:
    return (float(v[0]), float(v[1]), float(v[2]))


def _rows3(A: npt.NDArray[np.float64]) -> _Mat63T:
    return tuple(_floats3(row[:3]) for row in A)  # type: ignore[return-value]


def _floats6(v: npt.NDArray[np.float64]) -> _Row6:
    return (float(v[0]), float(v[1]), float(v[2]), float(v[3]), float(v[4]), float(v[5]))


@dataclass(frozen=True, slots=True, eq=False)
class PlantModel:
    """The constant part of the model, computed once from a VehicleParams.

    Build one with ``plant_model(params)`` (cached per params object) or ``PlantModel(params)``.

    Attributes:
        params: the vehicle.
        M: M = M_rb + M_a, 6x6, symmetrised (kg, kg m, kg m^2).
        M_inv: M^-1, 6x6.
    """

    params: VehicleParams
    M: Mat6 = field(init=False, repr=False)
    M_inv: Mat6 = field(init=False, repr=False)
    _k: _Consts = field(init=False, repr=False)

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
        # Plain floats for the hot path: numpy's per-call overhead dominates 3- and 6-vectors.
        rg_W_minus_rb_B = p.W * p.r_g - p.B * p.r_b
        k: _Consts = (
            _rows(M_rb),
            _rows(M_a),
            _rows3(M_a),
            _rows(M_inv),
            _floats6(p.D_lin),
            _floats6(p.D_quad),
            float(p.W - p.B),
            _floats3(rg_W_minus_rb_B),
        )
        object.__setattr__(self, "_k", k)

    def derivative_unchecked(
        self, s: list[float], tau: tuple[float, ...], v_c_n: tuple[float, ...]
    ) -> list[float]:
        """x_dot on plain floats, unchecked: the hot path of the integrator (as ``derivative``).

        Args:
            s: the 13 state values [p_n, q, nu] (q need not be exactly unit).
            tau: the 6 body-frame wrench values, N and N m.
            v_c_n: the 3 NED current components, m/s.

        Returns:
            A new list of 13 floats, x_dot.
        """
        M_rb, M_a, M_a3, M_inv, D_lin, D_quad, W_minus_B, rgb = self._k
        _, _, _, eta, e1, e2, e3, u, v, w, p, q, r = s
        # R(q) = I + 2 eta S(eps) + 2 S(eps)^2 (Fossen 2021, Eq. 2.72 as in interfaces.quaternion).
        e11, e22, e33 = e1 * e1, e2 * e2, e3 * e3
        e12, e13, e23 = e1 * e2, e1 * e3, e2 * e3
        n1, n2, n3 = eta * e1, eta * e2, eta * e3
        R00, R01, R02 = 1.0 - 2.0 * (e22 + e33), 2.0 * (e12 - n3), 2.0 * (e13 + n2)
        R10, R11, R12 = 2.0 * (e12 + n3), 1.0 - 2.0 * (e11 + e33), 2.0 * (e23 - n1)
        R20, R21, R22 = 2.0 * (e13 - n2), 2.0 * (e23 + n1), 1.0 - 2.0 * (e11 + e22)
        # v_c^b = R^T v_c^n; nu_r = nu - [v_c^b; 0]; nu_c_dot = [-omega x v_c^b; 0] (Ch. 10)
        cn, ce, cd = v_c_n
        cx = R00 * cn + R10 * ce + R20 * cd
        cy = R01 * cn + R11 * ce + R21 * cd
        cz = R02 * cn + R12 * ce + R22 * cd
        ur, vr, wr = u - cx, v - cy, w - cz
        dcx, dcy, dcz = cy * r - cz * q, cz * p - cx * r, cx * q - cy * p
        # C_rb(nu) nu = [omega x a; v x a + omega x b], [a; b] = M_rb nu (Thm 3.2).
        a0, a1, a2, b0, b1, b2 = [
            m0 * u + m1 * v + m2 * w + m3 * p + m4 * q + m5 * r
            for (m0, m1, m2, m3, m4, m5) in M_rb
        ]
        f0 = q * a2 - r * a1
        f1 = r * a0 - p * a2
        f2 = p * a1 - q * a0
        f3 = v * a2 - w * a1 + q * b2 - r * b1
        f4 = w * a0 - u * a2 + r * b0 - p * b2
        f5 = u * a1 - v * a0 + p * b1 - q * b0
        # C_a(nu_r) nu_r, the same with [a; b] = M_a nu_r (omega_r = omega).
        a0, a1, a2, b0, b1, b2 = [
            m0 * ur + m1 * vr + m2 * wr + m3 * p + m4 * q + m5 * r
            for (m0, m1, m2, m3, m4, m5) in M_a
        ]
        f0 += q * a2 - r * a1
        f1 += r * a0 - p * a2
        f2 += p * a1 - q * a0
        f3 += vr * a2 - wr * a1 + q * b2 - r * b1
        f4 += wr * a0 - ur * a2 + r * b0 - p * b2
        f5 += ur * a1 - vr * a0 + p * b1 - q * b0
        # D(nu_r) nu_r = (D_lin + D_quad |nu_r|) nu_r, diagonal.
        dl0, dl1, dl2, dl3, dl4, dl5 = D_lin
        dq0, dq1, dq2, dq3, dq4, dq5 = D_quad
        f0 += (dl0 + dq0 * abs(ur)) * ur
        f1 += (dl1 + dq1 * abs(vr)) * vr
        f2 += (dl2 + dq2 * abs(wr)) * wr
        f3 += (dl3 + dq3 * abs(p)) * p
        f4 += (dl4 + dq4 * abs(q)) * q
        f5 += (dl5 + dq5 * abs(r)) * r
        # g(q) = -[(W - B) k; (W r_g - B r_b) x k], k = R^T e_3 = third row of R (Eq. 4.6).
        gx, gy, gz = rgb
        f0 -= W_minus_B * R20
        f1 -= W_minus_B * R21
        f2 -= W_minus_B * R22
        f3 -= gy * R22 - gz * R21
        f4 -= gz * R20 - gx * R22
        f5 -= gx * R21 - gy * R20
        # M nu_dot = tau - (C_rb nu + C_a nu_r + D nu_r + g) + M_a nu_c_dot.
        t0, t1, t2, t3, t4, t5 = tau
        h0, h1, h2, h3, h4, h5 = [m0 * dcx + m1 * dcy + m2 * dcz for (m0, m1, m2) in M_a3]
        g0 = t0 - f0 + h0
        g1 = t1 - f1 + h1
        g2 = t2 - f2 + h2
        g3 = t3 - f3 + h3
        g4 = t4 - f4 + h4
        g5 = t5 - f5 + h5
        return [
            R00 * u + R01 * v + R02 * w,
            R10 * u + R11 * v + R12 * w,
            R20 * u + R21 * v + R22 * w,
            -0.5 * (e1 * p + e2 * q + e3 * r),
            0.5 * (eta * p + e2 * r - e3 * q),
            0.5 * (eta * q - e1 * r + e3 * p),
            0.5 * (eta * r + e1 * q - e2 * p),
            *[
                m0 * g0 + m1 * g1 + m2 * g2 + m3 * g3 + m4 * g4 + m5 * g5
                for (m0, m1, m2, m3, m4, m5) in M_inv
            ],
        ]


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
