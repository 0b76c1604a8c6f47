"""The control law's hot path compiled with numba: one step of the law on float64 arrays.

``law`` is a transcription of ``dp_service.reference`` (the law of docs/control-law.md, steps 1
and 2 and the adaptive extension, as numpy matrices; Fossen 2021 Eq. 2.57 and 2.72, Thm 3.2)
into scalar float code with the block structure written out: R^-1 = R^T, T^-1 in closed form,
C(nu) nu without forming C, M's off-diagonal nonzeros only. The tests hold the two equal to
rounding. On top of the bare law it applies the guards ``ControllerConfig`` configures.
``controller.step`` and ``controller.law_outputs`` call it; numba keeps IEEE semantics (no
fastmath). Compiled because the law runs once per state on a Zenoh callback thread
(docs/design-notes.md); cached on disk (``cache=True``), and ``warm()`` loads it ahead of use.

Layouts: PARAMETERS (P, which ``ControllerConfig`` builds), INPUTS (x), OUTPUTS (what ``law``
returns) and LOOP (``answer_odometry``'s state) are declared below as named fields, and every
offset the code uses is computed from them. The declarations are in this file because numba's
on-disk cache notices changes only in a compiled function's own file.
- P is followed by the off-diagonal nonzeros M_ij in ``off``'s order; off is (n, 2) int64 (i, j).
- Flags in P and in the outputs are 0.0 / 1.0.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

from interfaces.layouts import Fields
from runtime import wirekernel
from runtime.wirekernel import UNIT_EPS, odometry_values, wrench_bytes

__all__ = [
    "ALPHA",
    "ALPHA_DOT",
    "D_SIZE",
    "ESTIMATES",
    "ETA_D",
    "ETA_E",
    "FROZEN",
    "INPUTS",
    "LOOP",
    "LOOP_SIZE",
    "MAX_POSITION_SQ",
    "MAX_RATE_SQ",
    "MAX_SPEED_SQ",
    "N_OUT",
    "OUTPUTS",
    "PARAMETERS",
    "PROJECTED",
    "P_SIZE",
    "QUAT_TOLERANCE",
    "SATURATED",
    "SINGULAR",
    "TAU",
    "TAU_D",
    "TAU_U",
    "THETA",
    "V1",
    "V2",
    "X_SIZE",
    "Z1",
    "Z2",
    "answer_odometry",
    "law",
    "warm",
]

PARAMETERS = Fields(
    ("M_diag", 6), ("K1", 6), ("K2", 6), ("Gamma_theta", 12), ("Gamma_d", 6), ("tau_min", 6),
    ("tau_max", 6), ("theta_min", 12), ("theta_max", 12), ("tau_d_max", 6), ("eta_e_min", 1),
    ("limit_tau", 1), ("limit_estimates", 1), ("limit_tau_d", 1), ("freeze", 1),
)  # fmt: skip
"""P without the off-diagonal entries of M (which follow it)."""
INPUTS = Fields(("theta_hat", 12), ("tau_d_hat", 6), ("eta", 7), ("nu", 6), ("eta_d", 7))
"""x: the estimates, eta (unit q, scalar first), nu, eta_d (unit q)."""
OUTPUTS = Fields(
    ("tau", 6), ("tau_unsaturated", 6), ("theta_hat", 12), ("tau_d_hat", 6), ("z1", 6),
    ("z2", 6), ("alpha", 6), ("alpha_dot", 6), ("V1", 1), ("V2", 1), ("eta_e", 1),
    ("saturated", 6), ("projected", 1), ("frozen", 6), ("singular", 1),
)  # fmt: skip
"""What ``law`` returns; theta_hat and tau_d_hat are the next step's estimates."""
_CONSTANTS = (("eta_d", 7), ("max_position_sq", 1), ("max_speed_sq", 1), ("max_rate_sq", 1),
              ("quat_tolerance", 1))  # fmt: skip
LOOP = Fields(*((n, OUTPUTS[n].stop - OUTPUTS.at(n)) for n in OUTPUTS.names()), *_CONSTANTS)
"""``answer_odometry``'s state: the last outputs, then eta_d (normalised), max |p|^2, max |v|^2,
max |omega|^2 and the quaternion norm tolerance."""

_MD, _K1, _K2, _GT, _GD = (PARAMETERS.at(n) for n in ("M_diag", "K1", "K2", "Gamma_theta",
                                                      "Gamma_d"))  # fmt: skip
_TMIN, _TMAX, _THMIN, _THMAX, _TDMAX = (PARAMETERS.at(n) for n in (
    "tau_min", "tau_max", "theta_min", "theta_max", "tau_d_max"))  # fmt: skip
_ETA_MIN, _F_TAU, _F_BOX, _F_TD, _F_FREEZE = (PARAMETERS.at(n) for n in (
    "eta_e_min", "limit_tau", "limit_estimates", "limit_tau_d", "freeze"))  # fmt: skip
_OFF = PARAMETERS.size
P_SIZE = _OFF
"""Length of P without the off-diagonal entries."""
_X_TH, _X_TD, _X_ETA, _X_NU, _X_ETA_D = (INPUTS.at(n) for n in INPUTS.names())
X_SIZE = INPUTS.size

TAU, TAU_U, THETA, TAU_D = (OUTPUTS[n] for n in ("tau", "tau_unsaturated", "theta_hat",
                                                 "tau_d_hat"))  # fmt: skip
ESTIMATES = slice(THETA.start, TAU_D.stop)
"""Theta_hat+ then tau_d_hat+: the next step's estimates, in the order x takes them."""
Z1, Z2, ALPHA, ALPHA_DOT = (OUTPUTS[n] for n in ("z1", "z2", "alpha", "alpha_dot"))
V1, V2, ETA_E, PROJECTED, SINGULAR = (OUTPUTS.at(n) for n in ("V1", "V2", "eta_e", "projected",
                                                              "singular"))  # fmt: skip
SATURATED, FROZEN = OUTPUTS["saturated"], OUTPUTS["frozen"]
_TAU, _TAU_U, _THETA, _TAU_D = TAU.start, TAU_U.start, THETA.start, TAU_D.start
_Z1, _Z2, _ALPHA, _ALPHA_DOT = Z1.start, Z2.start, ALPHA.start, ALPHA_DOT.start
_SAT, _FROZEN = SATURATED.start, FROZEN.start
N_OUT = OUTPUTS.size
ETA_D = LOOP["eta_d"]
"""Where eta_d is in the loop's state."""
_ETA_D = ETA_D.start
MAX_POSITION_SQ, MAX_SPEED_SQ, MAX_RATE_SQ, QUAT_TOLERANCE = (LOOP.at(n) for n in (
    "max_position_sq", "max_speed_sq", "max_rate_sq", "quat_tolerance"))  # fmt: skip
LOOP_SIZE = LOOP.size
D_SIZE = LOOP_SIZE - N_OUT
"""The loop's constants after the law's outputs."""

_F64 = npt.NDArray[np.float64]
_I64 = npt.NDArray[np.int64]


@njit(cache=True)
def law(P: _F64, off: _I64, X: _F64, h: float) -> _F64:  # pragma: no cover - compiled
    """One step of the law (layouts in the module docstring). A new array."""
    o = np.empty(N_OUT)
    ie, iv, idd = _X_ETA, _X_NU, _X_ETA_D
    x, y, z = X[ie], X[ie + 1], X[ie + 2]
    qw, qx, qy, qz = X[ie + 3], X[ie + 4], X[ie + 5], X[ie + 6]
    u, v, w, p, q, r = X[iv], X[iv + 1], X[iv + 2], X[iv + 3], X[iv + 4], X[iv + 5]
    xd, yd, zd = X[idd], X[idd + 1], X[idd + 2]
    dw, dx, dy, dz = X[idd + 3], X[idd + 4], X[idd + 5], X[idd + 6]

    # dq = q_d* x q (Fossen 2021 Eq. 2.57), normalised, eta_e >= 0 (at eta_e = 0 exactly, the
    # first nonzero eps_e is made positive).
    ew = dw * qw + dx * qx + dy * qy + dz * qz
    ex = dw * qx - dx * qw - dy * qz + dz * qy
    ey = dw * qy + dx * qz - dy * qw - dz * qx
    ez = dw * qz - dx * qy + dy * qx - dz * qw
    sign = 1.0
    if ew < 0.0:
        sign = -1.0
    elif ew == 0.0:
        if ex != 0.0:
            sign = 1.0 if ex > 0.0 else -1.0
        elif ey != 0.0:
            sign = 1.0 if ey > 0.0 else -1.0
        elif ez != 0.0:
            sign = 1.0 if ez > 0.0 else -1.0
    s = sign * math.sqrt(ew * ew + ex * ex + ey * ey + ez * ez)
    ew, ex, ey, ez = ew / s + 0.0, ex / s, ey / s, ez / s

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

    # z1 = [p - p_d; 2 eps_e] (docs/control-law.md, step 1).
    z1_0, z1_1, z1_2 = x - xd, y - yd, z - zd
    z1_3, z1_4, z1_5 = 2.0 * ex, 2.0 * ey, 2.0 * ez
    k0, k1, k2, k3, k4, k5 = P[_K1], P[_K1 + 1], P[_K1 + 2], P[_K1 + 3], P[_K1 + 4], P[_K1 + 5]

    # T_b^-1 x = c (aa x + e (e.x) - a (e x x)), a = max(eta_e, eta_e_min) (controller docstring).
    eta_e_min = P[_ETA_MIN]
    singular = ew < eta_e_min
    a = eta_e_min if singular else ew
    aa = a * a
    c = 1.0 / (a * (aa + ex * ex + ey * ey + ez * ez))

    # g = J_e^-1 K1 z1 = -alpha (docs/control-law.md, step 1: the virtual control), R^-1 = R^T.
    x0, x1, x2 = k0 * z1_0, k1 * z1_1, k2 * z1_2
    gv0 = r00 * x0 + r10 * x1 + r20 * x2
    gv1 = r01 * x0 + r11 * x1 + r21 * x2
    gv2 = r02 * x0 + r12 * x1 + r22 * x2
    x0, x1, x2 = k3 * z1_3, k4 * z1_4, k5 * z1_5
    d = ex * x0 + ey * x1 + ez * x2
    gw0 = c * (aa * x0 + ex * d - a * (ey * x2 - ez * x1))
    gw1 = c * (aa * x1 + ey * d - a * (ez * x0 - ex * x2))
    gw2 = c * (aa * x2 + ez * d - a * (ex * x1 - ey * x0))

    # T_e omega and eps_e^T omega.
    tw0 = ew * p + ey * r - ez * q
    tw1 = ew * q + ez * p - ex * r
    tw2 = ew * r + ex * q - ey * p
    e_omega = ex * p + ey * q + ez * r

    # alpha_dot = J^-1 Jdot_e g - J^-1 K1 J_e nu (docs/control-law.md, alpha_dot), block by block.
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

    # z2 = nu - alpha (docs/control-law.md, step 2).
    z2 = np.empty(6)
    z2[0], z2[1], z2[2] = u + gv0, v + gv1, w + gv2
    z2[3], z2[4], z2[5] = p + gw0, q + gw1, r + gw2
    alpha_dot = np.empty(6)
    alpha_dot[0], alpha_dot[1], alpha_dot[2] = ad0, ad1, ad2
    alpha_dot[3], alpha_dot[4], alpha_dot[5] = ad3, ad4, ad5
    vel = X[_X_NU : _X_NU + 6]

    # M alpha_dot, M nu, M z2: the diagonal, then the off-diagonal nonzeros in order.
    M_ad = np.empty(6)
    M_nu = np.empty(6)
    M_z2 = np.empty(6)
    for i in range(6):
        m = P[_MD + i]
        M_ad[i] = m * alpha_dot[i]
        M_nu[i] = m * vel[i]
        M_z2[i] = m * z2[i]
    for k in range(off.shape[0]):
        i, j = off[k, 0], off[k, 1]
        m = P[_OFF + k]
        M_ad[i] += m * alpha_dot[j]
        M_nu[i] += m * vel[j]
        M_z2[i] += m * z2[j]
    a0, a1, a2, b0, b1, b2 = M_nu[0], M_nu[1], M_nu[2], M_nu[3], M_nu[4], M_nu[5]
    v2 = 0.5 * (z2[0] * M_z2[0] + z2[1] * M_z2[1] + z2[2] * M_z2[2]
                + z2[3] * M_z2[3] + z2[4] * M_z2[4] + z2[5] * M_z2[5])  # fmt: skip

    # tau = -J_e^T z1 - K2 z2 + M alpha_dot + C(nu) nu - Y(nu) Theta_hat - tau_d_hat
    # (docs/control-law.md, step 2 and the adaptive extension).
    th = X[_X_TH : _X_TH + 12]
    t0, t1, t2, t3, t4, t5 = (X[_X_TD], X[_X_TD + 1], X[_X_TD + 2], X[_X_TD + 3], X[_X_TD + 4],
                              X[_X_TD + 5])  # fmt: skip
    c0, c1, c2, c3, c4, c5 = P[_K2], P[_K2 + 1], P[_K2 + 2], P[_K2 + 3], P[_K2 + 4], P[_K2 + 5]
    tau_u = o[_TAU_U : _TAU_U + 6]
    tau_u[0] = (-(r00 * z1_0 + r10 * z1_1 + r20 * z1_2) - c0 * z2[0] + M_ad[0] + (q * a2 - r * a1)
                + (th[0] + th[1] * abs(u)) * u - t0)  # fmt: skip
    tau_u[1] = (-(r01 * z1_0 + r11 * z1_1 + r21 * z1_2) - c1 * z2[1] + M_ad[1] + (r * a0 - p * a2)
                + (th[2] + th[3] * abs(v)) * v - t1)  # fmt: skip
    tau_u[2] = (-(r02 * z1_0 + r12 * z1_1 + r22 * z1_2) - c2 * z2[2] + M_ad[2] + (p * a1 - q * a0)
                + (th[4] + th[5] * abs(w)) * w - t2)  # fmt: skip
    tau_u[3] = (-ew * z1_3 - c3 * z2[3] + M_ad[3] + ((v * a2 - w * a1) + (q * b2 - r * b1))
                + (th[6] + th[7] * abs(p)) * p - t3)  # fmt: skip
    tau_u[4] = (-ew * z1_4 - c4 * z2[4] + M_ad[4] + ((w * a0 - u * a2) + (r * b0 - p * b2))
                + (th[8] + th[9] * abs(q)) * q - t4)  # fmt: skip
    tau_u[5] = (-ew * z1_5 - c5 * z2[5] + M_ad[5] + ((u * a1 - v * a0) + (p * b1 - q * b0))
                + (th[10] + th[11] * abs(r)) * r - t5)  # fmt: skip

    limits = P[_F_TAU] != 0.0
    freeze = limits and P[_F_FREEZE] != 0.0
    for i in range(6):
        t = tau_u[i]
        sat = 0.0
        if limits:
            lo, hi = P[_TMIN + i], P[_TMAX + i]
            t = hi if t > hi else (lo if t < lo else t)
            sat = 1.0 if t != tau_u[i] else 0.0
        o[_TAU + i] = t
        o[_SAT + i] = sat
        o[_FROZEN + i] = sat if freeze else 0.0

    # Forward Euler: Theta_hat += dt Gamma_theta Y(nu)^T z2, tau_d_hat += dt Gamma_d z2.
    theta_new = o[_THETA : _THETA + 12]
    tau_d_new = o[_TAU_D : _TAU_D + 6]
    theta_new[:] = th
    tau_d_new[:] = X[_X_TD : _X_TD + 6]
    for i in range(6):
        if o[_FROZEN + i] != 0.0:
            continue
        n = vel[i]
        hz = h * z2[i]
        theta_new[2 * i] -= P[_GT + 2 * i] * n * hz
        theta_new[2 * i + 1] -= P[_GT + 2 * i + 1] * abs(n) * n * hz
        tau_d_new[i] += P[_GD + i] * hz

    # Box projection of the updated estimates (diagonal Gammas: clipping is the projection).
    projected = False
    if P[_F_BOX] != 0.0:
        for i in range(12):
            t = theta_new[i]
            lo, hi = P[_THMIN + i], P[_THMAX + i]
            clipped = lo if t < lo else (hi if t > hi else t)
            projected = projected or clipped != t
            theta_new[i] = clipped
    if P[_F_TD] != 0.0:
        for i in range(6):
            t = tau_d_new[i]
            m = P[_TDMAX + i]
            clipped = m if t > m else (-m if t < -m else t)
            projected = projected or clipped != t
            tau_d_new[i] = clipped

    o[_Z1], o[_Z1 + 1], o[_Z1 + 2], o[_Z1 + 3], o[_Z1 + 4], o[_Z1 + 5] = (
        z1_0, z1_1, z1_2, z1_3, z1_4, z1_5)  # fmt: skip
    o[_Z2 : _Z2 + 6] = z2
    o[_ALPHA], o[_ALPHA + 1], o[_ALPHA + 2] = -gv0, -gv1, -gv2
    o[_ALPHA + 3], o[_ALPHA + 4], o[_ALPHA + 5] = -gw0, -gw1, -gw2
    o[_ALPHA_DOT : _ALPHA_DOT + 6] = alpha_dot
    o[V1] = 0.5 * (z1_0 * z1_0 + z1_1 * z1_1 + z1_2 * z1_2
                   + z1_3 * z1_3 + z1_4 * z1_4 + z1_5 * z1_5)  # fmt: skip
    o[V2] = v2
    o[ETA_E] = ew
    o[PROJECTED] = 1.0 if projected else 0.0
    o[SINGULAR] = 1.0 if singular else 0.0
    return o


def warm() -> None:
    """Compile (or load from the on-disk cache) the kernel now rather than on first use."""
    P = np.zeros(P_SIZE + 1)
    P[_MD : _MD + 6] = 1.0
    P[_ETA_MIN] = 0.05
    X = np.zeros(X_SIZE)
    X[_X_ETA + 3] = X[_X_ETA_D + 3] = 1.0
    off = np.zeros((1, 2), dtype=np.int64)
    for a in (P, off):  # as ControllerConfig holds them: numba types read-only arrays apart
        a.setflags(write=False)
    law(P, off, X, 0.01)
    S = np.zeros(LOOP_SIZE)
    S[ETA_D.start + 3] = 1.0
    S[MAX_POSITION_SQ : QUAT_TOLERANCE + 1] = 1.0
    x = np.zeros(13)
    x[3] = 1.0
    answer_odometry(wirekernel.odometry_bytes(0, x).tobytes(), P, off, S, 0.01)
    wirekernel.warm()
    wirekernel.refresh(answer_odometry, _answer_agrees, "dp_service.kernel.answer_odometry")


def _answer_agrees() -> bool:
    """``answer_odometry`` on probe states (one needing its quaternion normalised) gives the bytes
    of the Python path: ``unpack_state``, normalise, ``law``, ``pack_wrench``."""
    from interfaces.layouts import ODOMETRY
    from interfaces.messages import _ODOMETRY_CODEC, pack_wrench, unpack_state

    P = np.zeros(P_SIZE + 1)
    P[_MD : _MD + 6] = 2.0
    P[_K1 : _K1 + 6] = 1.0
    P[_K2 : _K2 + 6] = 3.0
    P[_GD : _GD + 6] = 0.5
    P[_ETA_MIN] = 0.05
    off = np.zeros((1, 2), dtype=np.int64)
    for a in (P, off):
        a.setflags(write=False)
    S = np.zeros(LOOP_SIZE)
    S[TAU_D] = 0.25
    eta_d = [0.5, -0.2, 1.0, math.cos(0.3), 0.0, math.sin(0.3), 0.0]
    S[ETA_D] = eta_d
    S[MAX_POSITION_SQ], S[MAX_SPEED_SQ], S[MAX_RATE_SQ], S[QUAT_TOLERANCE] = 1e8, 400.0, 400.0, 1e-3
    for scale in (1.0, 1.0 + 2e-7):
        qw, qx, qy, qz = 0.9 * scale, 0.3 * scale, -0.2 * scale, math.sqrt(0.06) * scale
        values = [1.0, 2.0, 3.0, qx, qy, qz, qw, *([0.0] * 36), 0.1, 0.2, 0.3, 0.01, 0.02, 0.03,
                  *([0.0] * 36)]  # fmt: skip
        data = _ODOMETRY_CODEC.encode(5_000_000_123, ODOMETRY.default_strings, values)
        S_new, payload = answer_odometry(data, P, off, S, 0.01)
        stamp, eta, nu = unpack_state(data)
        w, x, y, z = eta[3:]
        n = math.sqrt(w * w + x * x + y * y + z * z)
        X = np.array([*S[ESTIMATES].tolist(), *eta[:3], w / n, x / n, y / n, z / n, *nu, *eta_d])
        o = law(P, off, X, 0.01)
        if (payload.tobytes() != pack_wrench(stamp, o[TAU].tolist())
                or S_new[:N_OUT].tolist() != o.tolist()):  # fmt: skip
            return False
    return True


@njit(cache=True)
def answer_odometry(  # pragma: no cover
    data: bytes, P: _F64, off: _I64, S: _F64, h: float
) -> tuple[_F64, npt.NDArray[np.uint8]]:
    """dp-service's usual answer in one call: an Odometry payload in, its WrenchStamped out.

    S, the loop's state (LOOP_SIZE,): the last step's outputs as ``law`` returns them (only
    Theta_hat+ and tau_d_hat+ are read) | eta_d with its quaternion normalised (7) |
    max |p|^2, max |v|^2, max |omega|^2 | the quaternion norm tolerance. h: dt, s.

    The state is read as ``interfaces.messages.unpack_state`` reads it (the wire quaternion
    normalised when |q|^2 is further than UNIT_EPS from 1, refused beyond the tolerance), taken
    only if plausible (``ControllerLoop._implausible``), normalised again as
    ``controller.step_values`` does, and the law's tau is encoded as ``pack_wrench`` does.

    Returns:
        (S+, payload): the new state (the law's outputs, then S's constants) and the wrench
        payload stamped as the state. An empty payload when this path does not apply (another
        layout, a bad quaternion, an implausible state, a non-finite tau): the caller then
        answers the general way, which names and counts what is wrong, and S+ means nothing.
    """
    stamp, v = odometry_values(data)
    if stamp < 0:
        return S, np.zeros(0, dtype=np.uint8)
    x, y, z, w, qx, qy, qz = v[0], v[1], v[2], v[3], v[4], v[5], v[6]
    n2 = qx * qx + qy * qy + qz * qz + w * w
    if not abs(n2 - 1.0) <= UNIT_EPS:
        n = math.sqrt(n2)
        if abs(n - 1.0) > S[QUAT_TOLERANCE]:
            return S, np.zeros(0, dtype=np.uint8)
        w, qx, qy, qz = w / n, qx / n, qy / n, qz / n
    u, vv, ww, p, q, r = v[7], v[8], v[9], v[10], v[11], v[12]
    if not (x * x + y * y + z * z <= S[MAX_POSITION_SQ]
            and u * u + vv * vv + ww * ww <= S[MAX_SPEED_SQ]
            and p * p + q * q + r * r <= S[MAX_RATE_SQ]):  # fmt: skip
        return S, np.zeros(0, dtype=np.uint8)
    norm = math.sqrt(w * w + qx * qx + qy * qy + qz * qz)
    X = np.empty(X_SIZE)
    X[_X_TH : _X_TD + 6] = S[_THETA : _TAU_D + 6]
    ie = _X_ETA
    X[ie], X[ie + 1], X[ie + 2] = x, y, z
    X[ie + 3], X[ie + 4], X[ie + 5], X[ie + 6] = w / norm, qx / norm, qy / norm, qz / norm
    X[_X_NU : _X_NU + 6] = v[7:13]
    X[_X_ETA_D : _X_ETA_D + 7] = S[_ETA_D : _ETA_D + 7]
    o = law(P, off, X, h)
    payload = wrench_bytes(stamp, o[_TAU : _TAU + 6].copy())
    out = np.empty(LOOP_SIZE)
    out[:N_OUT] = o
    out[N_OUT:] = S[N_OUT:]
    return out, payload
