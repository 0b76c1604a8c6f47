"""Scoring a run: errors, settling times, summaries. Pure functions over arrays."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from interfaces.arrays import Vec

__all__ = ["RunMetrics", "attitude_errors_deg", "position_errors", "settling_time"]


def position_errors(eta: npt.NDArray[np.float64], eta_d: npt.NDArray[np.float64]) -> Vec:
    """|p - p_d| in m per sample; eta and eta_d are (N, 7).

    Written out column by column: numpy's reductions (``norm``, ``einsum``) may sum in an order
    that depends on the arrays' memory alignment, and a run must score the same to the last bit
    wherever its states were computed."""
    d = eta[:, :3] - eta_d[:, :3]
    e_p: Vec = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
    return e_p


def attitude_errors_deg(eta: npt.NDArray[np.float64], eta_d: npt.NDArray[np.float64]) -> Vec:
    """Smallest rotation angle between q and q_d in deg per sample (sign-invariant)."""
    q, q_d = eta[:, 3:], eta_d[:, 3:]  # column by column, as in position_errors
    d: Vec = np.abs(q[:, 0] * q_d[:, 0] + q[:, 1] * q_d[:, 1] + q[:, 2] * q_d[:, 2]
                    + q[:, 3] * q_d[:, 3])  # fmt: skip
    return np.degrees(2.0 * np.arccos(np.clip(d, 0.0, 1.0)))


def settling_time(t: Vec, err: Vec, tol: float, t_from: float = 0.0) -> float | None:
    """First time (s, measured from ``t_from``) after which ``err`` stays below ``tol``; None if
    never."""
    mask = t >= t_from
    tt, ee = t[mask], err[mask]
    if len(ee) == 0 or ee[-1] >= tol:
        return None
    above = np.nonzero(ee >= tol)[0]
    if len(above) == 0:
        return float(tt[0] - t_from)
    return float(tt[above[-1] + 1] - t_from)


@dataclass(frozen=True, slots=True)
class RunMetrics:
    """Headline figures of a run (after the last setpoint change)."""

    final_position_error_m: float
    final_attitude_error_deg: float
    position_settling_s: float | None
    attitude_settling_s: float | None
    max_position_error_m: float
    max_attitude_error_deg: float
    finite: bool

    @classmethod
    def compute(cls, t: Vec, eta: npt.NDArray[np.float64], eta_d: npt.NDArray[np.float64], *,
                t_from: float, position_tol: float,
                attitude_tol_deg: float) -> RunMetrics:  # fmt: skip
        e_p = position_errors(eta, eta_d)
        e_q = attitude_errors_deg(eta, eta_d)
        finite = bool(np.isfinite(eta).all())
        return cls(
            final_position_error_m=float(e_p[-1]),
            final_attitude_error_deg=float(e_q[-1]),
            position_settling_s=settling_time(t, e_p, position_tol, t_from),
            attitude_settling_s=settling_time(t, e_q, attitude_tol_deg, t_from),
            max_position_error_m=float(np.nanmax(e_p)) if finite else math.nan,
            max_attitude_error_deg=float(np.nanmax(e_q)) if finite else math.nan,
            finite=finite,
        )
