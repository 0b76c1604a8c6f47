"""The delay guard: the measured state carried over the known loop delay with the nominal model.

A state that reaches the controller d_s old, and a wrench that acts d_w after it is sent, make a
loop delay d = d_s + d_w. Over it the vehicle moves under the wrenches already sent: the state
the controller's next wrench will meet is that of d later than the one measured, and with d an
integer n of control periods the wrenches acting in between are exactly the last n sent. The
guard hands the law that predicted state instead of the measured one (a Smith-predictor-like
state predictor; the law itself is unchanged).

The model is the law's own (docs/control-law.md (A*), (B*)): p_dot = R(q) v,
q_dot = 1/2 q (x) [0, omega], M nu_dot = tau + tau_d_hat - C(nu) nu - D_hat(nu) nu with
D_hat(nu) nu = -Y(nu) Theta_hat (the current estimates); one classical RK4 step per period, q
renormalised. Pure: no I/O, no clock, the arguments are not changed.

The propagation is compiled with numba (cached on disk, IEEE semantics: no fastmath), so that
the guard does not dominate a guarded in-process run (``hil margin``); the figures are in
docs/design-notes.md.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache

import numpy as np
import numpy.typing as npt
from numba import njit

from interfaces.arrays import Mat6, Vec

__all__ = ["MAX_PREDICTOR_DELAY_S", "predict", "predictor_periods"]

MAX_PREDICTOR_DELAY_S = 1.0
"""Largest loop delay the guard accepts, s."""

_F64 = npt.NDArray[np.float64]


def predictor_periods(delay: float, rate_hz: float) -> int:
    """The delay as a whole number of control periods (the loops' delays are whole periods)."""
    return round(delay * rate_hz)


@lru_cache(maxsize=8)
def _inverse(M: bytes) -> _F64:
    """M^-1 of the 6x6 float64 matrix whose bytes are ``M`` (a controller has one M: this saves
    an inversion per state)."""
    out = np.linalg.inv(np.frombuffer(M, dtype=np.float64).reshape(6, 6))
    out.setflags(write=False)
    return np.ascontiguousarray(out)


@njit(cache=True)
def _derivative(
    s: _F64, tau: _F64, M: _F64, M_inv: _F64, theta_hat: _F64, tau_d_hat: _F64, out: _F64
) -> None:  # pragma: no cover - compiled
    """x_dot (13,) of the nominal model (module docstring) at s (13,) under tau (6,), into out."""
    w, e1, e2, e3 = s[3], s[4], s[5], s[6]
    u, v, ww, p, qq, r = s[7], s[8], s[9], s[10], s[11], s[12]
    # R(q) v (Fossen 2021, Eq. 2.72)
    out[0] = ((1.0 - 2.0 * (e2 * e2 + e3 * e3)) * u + 2.0 * (e1 * e2 - e3 * w) * v
              + 2.0 * (e1 * e3 + e2 * w) * ww)  # fmt: skip
    out[1] = (2.0 * (e1 * e2 + e3 * w) * u + (1.0 - 2.0 * (e1 * e1 + e3 * e3)) * v
              + 2.0 * (e2 * e3 - e1 * w) * ww)  # fmt: skip
    out[2] = (2.0 * (e1 * e3 - e2 * w) * u + 2.0 * (e2 * e3 + e1 * w) * v
              + (1.0 - 2.0 * (e1 * e1 + e2 * e2)) * ww)  # fmt: skip
    out[3] = -0.5 * (e1 * p + e2 * qq + e3 * r)
    out[4] = 0.5 * (w * p + e2 * r - e3 * qq)
    out[5] = 0.5 * (w * qq - e1 * r + e3 * p)
    out[6] = 0.5 * (w * r + e1 * qq - e2 * p)
    a0 = a1 = a2 = b0 = b1 = b2 = 0.0
    for j in range(6):
        nj = s[7 + j]
        a0 += M[0, j] * nj
        a1 += M[1, j] * nj
        a2 += M[2, j] * nj
        b0 += M[3, j] * nj
        b1 += M[4, j] * nj
        b2 += M[5, j] * nj
    # C(nu) nu = [nu2 x a; nu1 x a + nu2 x b], [a; b] = M nu (Thm 3.2)
    c0 = qq * a2 - r * a1
    c1 = r * a0 - p * a2
    c2 = p * a1 - qq * a0
    c3 = (v * a2 - ww * a1) + (qq * b2 - r * b1)
    c4 = (ww * a0 - u * a2) + (r * b0 - p * b2)
    c5 = (u * a1 - v * a0) + (p * b1 - qq * b0)
    f0 = tau[0] + tau_d_hat[0] - c0 - (theta_hat[0] * u + theta_hat[1] * abs(u) * u)
    f1 = tau[1] + tau_d_hat[1] - c1 - (theta_hat[2] * v + theta_hat[3] * abs(v) * v)
    f2 = tau[2] + tau_d_hat[2] - c2 - (theta_hat[4] * ww + theta_hat[5] * abs(ww) * ww)
    f3 = tau[3] + tau_d_hat[3] - c3 - (theta_hat[6] * p + theta_hat[7] * abs(p) * p)
    f4 = tau[4] + tau_d_hat[4] - c4 - (theta_hat[8] * qq + theta_hat[9] * abs(qq) * qq)
    f5 = tau[5] + tau_d_hat[5] - c5 - (theta_hat[10] * r + theta_hat[11] * abs(r) * r)
    for i in range(6):
        out[7 + i] = (M_inv[i, 0] * f0 + M_inv[i, 1] * f1 + M_inv[i, 2] * f2
                      + M_inv[i, 3] * f3 + M_inv[i, 4] * f4 + M_inv[i, 5] * f5)  # fmt: skip


def predict(M: Mat6, theta_hat: Vec, tau_d_hat: Vec, x: Vec, sent: Sequence[Vec], dt: float) -> Vec:
    """The state (13,) = [p_n, q, nu] ``len(sent)`` periods of ``dt`` s after ``x``, under the
    wrenches ``sent`` (oldest first, each (6,), N and N m, held over one period), with the
    nominal inertia ``M`` (6, 6) and the estimates ``theta_hat`` (12,), ``tau_d_hat`` (6,).
    A new array; ``x`` itself (a copy) when ``sent`` is empty, or when the prediction leaves the
    finite numbers (a diverging run: the law then gets the measured state, never a NaN)."""
    s = np.array(x, dtype=np.float64)
    if not sent:
        return s
    M = np.ascontiguousarray(M, dtype=np.float64)
    M_inv = _inverse(M.tobytes())
    taus = np.array(sent, dtype=np.float64).reshape(-1, 6)
    th = np.ascontiguousarray(theta_hat, dtype=np.float64)
    td = np.ascontiguousarray(tau_d_hat, dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        s = _propagate(s, taus, M, M_inv, th, td, float(dt))
    return s if bool(np.isfinite(s).all()) else np.array(x, dtype=np.float64)


@njit(cache=True)
def _propagate(
    x: _F64, sent: _F64, M: _F64, M_inv: _F64, theta_hat: _F64, tau_d_hat: _F64, h: float
) -> _F64:  # pragma: no cover - compiled
    """x (13,) carried over the rows of ``sent`` (n, 6), one classical RK4 step of h s each, q
    renormalised; it stops at a state that left the finite numbers. A new array."""
    s = x.copy()
    y = np.empty(13)
    k1, k2, k3, k4 = np.empty(13), np.empty(13), np.empty(13), np.empty(13)
    hh, h6 = 0.5 * h, h / 6.0
    for k in range(sent.shape[0]):
        tau = sent[k]
        _derivative(s, tau, M, M_inv, theta_hat, tau_d_hat, k1)
        for i in range(13):
            y[i] = s[i] + hh * k1[i]
        _derivative(y, tau, M, M_inv, theta_hat, tau_d_hat, k2)
        for i in range(13):
            y[i] = s[i] + hh * k2[i]
        _derivative(y, tau, M, M_inv, theta_hat, tau_d_hat, k3)
        for i in range(13):
            y[i] = s[i] + h * k3[i]
        _derivative(y, tau, M, M_inv, theta_hat, tau_d_hat, k4)
        for i in range(13):
            s[i] = s[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])
        n = math.sqrt(s[3] * s[3] + s[4] * s[4] + s[5] * s[5] + s[6] * s[6])
        if not math.isfinite(n) or n == 0.0:
            return s
        for i in range(3, 7):
            s[i] = s[i] / n
    return s
