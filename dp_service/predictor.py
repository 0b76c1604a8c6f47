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
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from interfaces.arrays import Mat6, Vec
from interfaces.kinetics import coriolis_times_nu
from interfaces.quaternion import rotation_matrix

__all__ = ["MAX_PREDICTOR_DELAY_S", "predict", "predictor_periods"]

MAX_PREDICTOR_DELAY_S = 1.0
"""Largest loop delay the guard accepts, s."""


def predictor_periods(delay: float, rate_hz: float) -> int:
    """The delay as a whole number of control periods (the loops' delays are whole periods)."""
    return round(delay * rate_hz)


def _derivative(x: Vec, tau: Vec, M: Mat6, M_inv: Mat6, theta_hat: Vec, tau_d_hat: Vec) -> Vec:
    q = x[3:7]
    nu = x[7:13]
    out = np.empty(13)
    out[0:3] = rotation_matrix(q) @ nu[:3]
    w, e1, e2, e3 = q
    p, qq, r = nu[3:]
    out[3] = -0.5 * (e1 * p + e2 * qq + e3 * r)
    out[4] = 0.5 * (w * p + e2 * r - e3 * qq)
    out[5] = 0.5 * (w * qq - e1 * r + e3 * p)
    out[6] = 0.5 * (w * r + e1 * qq - e2 * p)
    damping = theta_hat[0::2] * nu + theta_hat[1::2] * np.abs(nu) * nu
    out[7:13] = M_inv @ (tau + tau_d_hat - coriolis_times_nu(M, nu) - damping)
    return out


def predict(M: Mat6, theta_hat: Vec, tau_d_hat: Vec, x: Vec, sent: Sequence[Vec],
            dt: float) -> Vec:  # fmt: skip
    """The state (13,) = [p_n, q, nu] ``len(sent)`` periods of ``dt`` s after ``x``, under the
    wrenches ``sent`` (oldest first, each (6,), N and N m, held over one period), with the
    nominal inertia ``M`` (6, 6) and the estimates ``theta_hat`` (12,), ``tau_d_hat`` (6,).
    A new array; ``x`` itself (a copy) when ``sent`` is empty, or when the prediction leaves the
    finite numbers (a diverging run: the law then gets the measured state, never a NaN)."""
    s = np.array(x, dtype=np.float64)
    if not sent:
        return s
    M_inv = np.asarray(np.linalg.inv(M), dtype=np.float64)
    h, hh = dt, 0.5 * dt
    with np.errstate(over="ignore", invalid="ignore"):
        s = _propagate(s, sent, M, M_inv, theta_hat, tau_d_hat, h, hh)
    return s if bool(np.isfinite(s).all()) else np.array(x, dtype=np.float64)


def _propagate(s: Vec, sent: Sequence[Vec], M: Mat6, M_inv: Mat6, theta_hat: Vec, tau_d_hat: Vec,
               h: float, hh: float) -> Vec:  # fmt: skip
    for tau in sent:
        k1 = _derivative(s, tau, M, M_inv, theta_hat, tau_d_hat)
        k2 = _derivative(s + hh * k1, tau, M, M_inv, theta_hat, tau_d_hat)
        k3 = _derivative(s + hh * k2, tau, M, M_inv, theta_hat, tau_d_hat)
        k4 = _derivative(s + h * k3, tau, M, M_inv, theta_hat, tau_d_hat)
        s = s + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
        n = math.sqrt(float(s[3:7] @ s[3:7]))
        if not math.isfinite(n) or n == 0.0:
            return s
        s[3:7] = s[3:7] / n
    return s
