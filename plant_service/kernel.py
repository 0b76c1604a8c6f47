"""The plant's hot path compiled with numba: x_dot and fixed-step RK4 over one period.

``derivative`` is a transcription of ``plant_service.reference.reference_derivative`` (the model
of ``plant_service.model``'s docstring: Fossen 2021 Ch. 10 relative-velocity form, Thm 3.2
Coriolis, Eq. 4.6 restoring forces, Eq. 2.72 R(q), as numpy matrices) into scalar float code on
float64 arrays, with M^-1 precomputed; the tests hold the two equal to rounding. numba keeps
IEEE semantics (no fastmath). Compiled because every state costs one period of RK4, four x_dot
evaluations (docs/design-notes.md); cached on disk (``cache=True``), and ``warm()`` loads it
ahead of use.

Constants ``K`` (``PlantModel.kernel_constants``), a flat read-only float64 array:
M_rb (36, row major) | M_a (36) | M^-1 (36) | D_lin (6) | D_quad (6) | W - B | W r_g - B r_b (3).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

from runtime import wirekernel
from runtime.wirekernel import odometry_bytes, wrench_bytes, wrench_values

__all__ = [
    "K_SIZE",
    "L_SIZE",
    "R_CLIPPED",
    "R_SIZE",
    "R_TAU",
    "derivative",
    "lockstep_constants",
    "lockstep_period",
    "rk4_period",
    "warm",
]

_M_RB, _M_A, _M_INV, _D_LIN, _D_QUAD, _W_B, _RGB = 0, 36, 72, 108, 114, 120, 121
K_SIZE = 124
"""Length of the constants array."""

_F64 = npt.NDArray[np.float64]
_U8 = npt.NDArray[np.uint8]


@njit(cache=True)
def derivative(s: _F64, tau: _F64, v_c_n: _F64, K: _F64) -> _F64:  # pragma: no cover - compiled
    """x_dot (13,) of state s (13,) under the body wrench tau (6,, N, N m) in the NED current
    v_c_n (3,, m/s); the operations of ``PlantModel.derivative_unchecked``. A new array."""
    eta, e1, e2, e3 = s[3], s[4], s[5], s[6]
    u, v, w, p, q, r = s[7], s[8], s[9], s[10], s[11], s[12]
    # R(q) = I + 2 eta S(eps) + 2 S(eps)^2 (Fossen 2021, Eq. 2.72).
    e11, e22, e33 = e1 * e1, e2 * e2, e3 * e3
    e12, e13, e23 = e1 * e2, e1 * e3, e2 * e3
    n1, n2, n3 = eta * e1, eta * e2, eta * e3
    R00, R01, R02 = 1.0 - 2.0 * (e22 + e33), 2.0 * (e12 - n3), 2.0 * (e13 + n2)
    R10, R11, R12 = 2.0 * (e12 + n3), 1.0 - 2.0 * (e11 + e33), 2.0 * (e23 - n1)
    R20, R21, R22 = 2.0 * (e13 - n2), 2.0 * (e23 + n1), 1.0 - 2.0 * (e11 + e22)
    # v_c^b = R^T v_c^n; nu_r = nu - [v_c^b; 0]; nu_c_dot = [-omega x v_c^b; 0] (Ch. 10).
    cn, ce, cd = v_c_n[0], v_c_n[1], v_c_n[2]
    cx = R00 * cn + R10 * ce + R20 * cd
    cy = R01 * cn + R11 * ce + R21 * cd
    cz = R02 * cn + R12 * ce + R22 * cd
    ur, vr, wr = u - cx, v - cy, w - cz
    dcx, dcy, dcz = cy * r - cz * q, cz * p - cx * r, cx * q - cy * p
    # C_rb(nu) nu = [omega x a; v x a + omega x b], [a; b] = M_rb nu (Thm 3.2).
    ab = np.empty(6)
    for i in range(6):
        o = _M_RB + 6 * i
        ab[i] = K[o] * u + K[o + 1] * v + K[o + 2] * w + K[o + 3] * p + K[o + 4] * q + K[o + 5] * r
    a0, a1, a2, b0, b1, b2 = ab[0], ab[1], ab[2], ab[3], ab[4], ab[5]
    f0 = q * a2 - r * a1
    f1 = r * a0 - p * a2
    f2 = p * a1 - q * a0
    f3 = v * a2 - w * a1 + q * b2 - r * b1
    f4 = w * a0 - u * a2 + r * b0 - p * b2
    f5 = u * a1 - v * a0 + p * b1 - q * b0
    # C_a(nu_r) nu_r, the same with [a; b] = M_a nu_r (omega_r = omega).
    for i in range(6):
        o = _M_A + 6 * i
        ab[i] = (K[o] * ur + K[o + 1] * vr + K[o + 2] * wr + K[o + 3] * p + K[o + 4] * q
                 + K[o + 5] * r)  # fmt: skip
    a0, a1, a2, b0, b1, b2 = ab[0], ab[1], ab[2], ab[3], ab[4], ab[5]
    f0 += q * a2 - r * a1
    f1 += r * a0 - p * a2
    f2 += p * a1 - q * a0
    f3 += vr * a2 - wr * a1 + q * b2 - r * b1
    f4 += wr * a0 - ur * a2 + r * b0 - p * b2
    f5 += ur * a1 - vr * a0 + p * b1 - q * b0
    # D(nu_r) nu_r = (D_lin + D_quad |nu_r|) nu_r, diagonal.
    f0 += (K[_D_LIN] + K[_D_QUAD] * abs(ur)) * ur
    f1 += (K[_D_LIN + 1] + K[_D_QUAD + 1] * abs(vr)) * vr
    f2 += (K[_D_LIN + 2] + K[_D_QUAD + 2] * abs(wr)) * wr
    f3 += (K[_D_LIN + 3] + K[_D_QUAD + 3] * abs(p)) * p
    f4 += (K[_D_LIN + 4] + K[_D_QUAD + 4] * abs(q)) * q
    f5 += (K[_D_LIN + 5] + K[_D_QUAD + 5] * abs(r)) * r
    # g(q) = -[(W - B) k; (W r_g - B r_b) x k], k = R^T e_3 = third row of R (Eq. 4.6).
    W_minus_B = K[_W_B]
    gx, gy, gz = K[_RGB], K[_RGB + 1], K[_RGB + 2]
    f0 -= W_minus_B * R20
    f1 -= W_minus_B * R21
    f2 -= W_minus_B * R22
    f3 -= gy * R22 - gz * R21
    f4 -= gz * R20 - gx * R22
    f5 -= gx * R21 - gy * R20
    # M nu_dot = tau - (C_rb nu + C_a nu_r + D nu_r + g) + M_a nu_c_dot.
    g = np.empty(6)
    f = (f0, f1, f2, f3, f4, f5)
    for i in range(6):
        o = _M_A + 6 * i
        g[i] = tau[i] - f[i] + (K[o] * dcx + K[o + 1] * dcy + K[o + 2] * dcz)
    out = np.empty(13)
    out[0] = R00 * u + R01 * v + R02 * w
    out[1] = R10 * u + R11 * v + R12 * w
    out[2] = R20 * u + R21 * v + R22 * w
    out[3] = -0.5 * (e1 * p + e2 * q + e3 * r)
    out[4] = 0.5 * (eta * p + e2 * r - e3 * q)
    out[5] = 0.5 * (eta * q - e1 * r + e3 * p)
    out[6] = 0.5 * (eta * r + e1 * q - e2 * p)
    for i in range(6):
        o = _M_INV + 6 * i
        out[7 + i] = (K[o] * g[0] + K[o + 1] * g[1] + K[o + 2] * g[2] + K[o + 3] * g[3]
                      + K[o + 4] * g[4] + K[o + 5] * g[5])  # fmt: skip
    return out


@njit(cache=True)
def _rk4_step(s: _F64, tau: _F64, v_c_n: _F64, K: _F64, h: float) -> _F64:  # pragma: no cover
    """One classical RK4 step, then q /= |q| (RK4 keeps |q| = 1 only to O(h^5))."""
    hh = 0.5 * h
    k1 = derivative(s, tau, v_c_n, K)
    k2 = derivative(s + hh * k1, tau, v_c_n, K)
    k3 = derivative(s + hh * k2, tau, v_c_n, K)
    k4 = derivative(s + h * k3, tau, v_c_n, K)
    h6 = h / 6.0
    out = s + h6 * (k1 + 2.0 * (k2 + k3) + k4)
    inv = 1.0 / math.sqrt(out[3] * out[3] + out[4] * out[4] + out[5] * out[5] + out[6] * out[6])
    for i in range(3, 7):
        out[i] = out[i] * inv
    return out


@njit(cache=True)
def rk4_period(  # pragma: no cover - compiled
    s: _F64, tau: _F64, v_c_n: _F64, K: _F64, n: int, h: float, h_last: float
) -> _F64:
    """n RK4 steps with tau held: n - 1 of h, then one of h_last. A new (13,) array."""
    if n == 0:
        return s.copy()
    for _ in range(n - 1):
        s = _rk4_step(s, tau, v_c_n, K, h)
    return _rk4_step(s, tau, v_c_n, K, h_last)


# L, the lockstep constants (``lockstep_constants``): v_c_n (3) | tau_min (6) | tau_max (6) |
# n | h | h_last.
_L_VC, _L_MIN, _L_MAX, _L_N, _L_H, _L_HLAST = 0, 3, 9, 15, 16, 17
L_SIZE = 18
R_SIZE = 20
"""Length of ``lockstep_period``'s float output: x+ (13) | tau applied (6) | clipped."""
R_TAU = slice(13, 19)
"""Where the applied tau is in ``lockstep_period``'s float output."""
R_CLIPPED = 19


def lockstep_constants(current: _F64, tau_min: _F64, tau_max: _F64, n: int, h: float,
                       h_last: float) -> _F64:  # fmt: skip
    """The read-only L array of ``lockstep_period``."""
    L = np.concatenate([current, tau_min, tau_max, [float(n), h, h_last]])
    L.setflags(write=False)
    return L


@njit(cache=True)
def lockstep_period(data: bytes, s: _F64, L: _F64, K: _F64, stamp: int,
                    next_stamp: int) -> tuple[_F64, _U8]:  # fmt: skip  # pragma: no cover
    """One lockstep period from the wrench payload to the next state's payload.

    The wrench must be in the fixed layout (``runtime.wirekernel``) and stamped ``stamp``.
    It is clipped axis by axis to [tau_min, tau_max] (``min(max(t, lo), hi)``, as the service's
    ``_apply``), held over one period of n RK4 steps from s (13,) as ``rk4_period``, and the
    state at the end is encoded with ``next_stamp``.

    Returns:
        (r, payload): r = x+ (13) | tau applied (6) | clipped (1.0 if any axis was) and the
        Odometry payload; an empty payload when this path does not apply (another layout or
        stamp, a state ``pack_state`` would not take in one call): the caller then does the
        period the general way.
    """
    r = np.empty(R_SIZE)
    got, command = wrench_values(data)
    if got != stamp:
        return r, np.zeros(0, dtype=np.uint8)
    tau = np.empty(6)
    clipped = 0.0
    for i in range(6):
        t = command[i]
        v = t
        if L[_L_MIN + i] > v:
            v = L[_L_MIN + i]
        if L[_L_MAX + i] < v:
            v = L[_L_MAX + i]
        if v != t:
            clipped = 1.0
        tau[i] = v
    x = rk4_period(
        s[:13].copy(), tau, L[_L_VC : _L_VC + 3].copy(), K, int(L[_L_N]), L[_L_H], L[_L_HLAST]
    )
    payload = odometry_bytes(next_stamp, x)
    r[:13] = x
    r[R_TAU] = tau
    r[R_CLIPPED] = clipped
    return r, payload


def warm() -> None:
    """Compile (or load from the on-disk cache) every kernel now rather than on first use."""
    K = np.zeros(K_SIZE)
    K[_M_INV] = K[_M_INV + 7] = K[_M_INV + 14] = K[_M_INV + 21] = K[_M_INV + 28] = 1.0
    K[_M_INV + 35] = 1.0
    K.setflags(write=False)  # as PlantModel holds it: numba types read-only arrays apart
    s = np.zeros(13)
    s[3] = 1.0
    rk4_period(s, np.zeros(6), np.zeros(3), K, 1, 1e-3, 1e-3)
    L = lockstep_constants(np.zeros(3), np.full(6, -1.0), np.ones(6), 1, 1e-3, 1e-3)
    lockstep_period(wrench_bytes(0, np.zeros(6)).tobytes(), s, L, K, 0, 1)
    wirekernel.warm()
    wirekernel.refresh(lockstep_period, _lockstep_agrees, "plant_service.kernel.lockstep_period")


def _lockstep_agrees() -> bool:
    """``lockstep_period`` on a probe wrench (one axis clipped) gives the bytes of the Python
    path: ``unpack_wrench``, clip, ``rk4_period``, ``pack_state``."""
    from interfaces.messages import pack_state, pack_wrench, unpack_wrench

    K = np.zeros(K_SIZE)
    for i in range(6):
        K[_M_INV + 7 * i] = 0.5
        K[_D_LIN + i] = 2.0
    K.setflags(write=False)
    lo, hi = np.full(6, -5.0), np.full(6, 5.0)
    L = lockstep_constants(np.array([0.1, 0.0, 0.0]), lo, hi, 2, 1e-3, 5e-4)
    s = np.array([1.0, 2.0, 3.0, 0.9, 0.3, -0.2, math.sqrt(0.06), 0.1, 0.2, 0.3, 0.01, 0.02, 0.03])
    command = [1.0, -2.0, 7.0, 0.5, -0.25, 0.125]
    stamp, next_stamp = 3_000_000_000_123, 3_000_001_500_123
    r, payload = lockstep_period(pack_wrench(stamp, command), s, L, K, stamp, next_stamp)
    _, tau = unpack_wrench(pack_wrench(stamp, command))
    applied = [min(max(t, a), b) for t, a, b in zip(tau, lo.tolist(), hi.tolist(), strict=True)]
    x = rk4_period(
        s.copy(), np.array(applied), np.array([0.1, 0.0, 0.0]), K, 2, 1e-3, 5e-4
    ).tolist()
    return (payload.tobytes() == pack_state(next_stamp, x[:7], x[7:]) and r[:13].tolist() == x
            and r[R_TAU].tolist() == applied and r[R_CLIPPED] == 1.0)  # fmt: skip
