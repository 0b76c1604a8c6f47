"""Fixed-step integration of the plant model: classical RK4, q renormalised after every step.

The model (plant_service.model) only returns x_dot. This module checks the inputs and counts
the steps; the RK4 steps themselves run compiled (``plant_service.kernel.rk4_period``), and
``rk4_step`` is the same scheme for any x_dot in Python. The wrench is zero-order held over a
call.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt

from interfaces.arrays import Vec, as_vector
from physics.quaternion import check_unit_quaternion
from physics.vehicle import VehicleParams
from plant_service import kernel
from plant_service.model import STATE_SIZE, PlantModel, Q, plant_model

__all__ = ["DEFAULT_STEP", "MAX_STEP", "PeriodStepper", "integrate", "rk4_step", "step_count"]

DEFAULT_STEP = 0.001
"""Default internal step h, s."""
MAX_STEP = 0.005
"""Largest h ``integrate`` accepts unless told otherwise (``h_max``), s."""

_REMAINDER_TOLERANCE = 1e-6
"""A remainder shorter than this fraction of h is folded into the last step, not stepped alone."""


def rk4_step(f: Callable[[Vec, Vec], Vec], x: npt.ArrayLike, u: npt.ArrayLike, h: float) -> Vec:
    """One classical fourth-order Runge-Kutta step of x_dot = f(x, u), u held over the step.

    Generic: no quaternion normalisation (``integrate`` does that for the plant).

    Args:
        f: x_dot = f(x, u), an array shaped like x; it is handed read-only arrays.
        x: state (n,); not mutated.
        u: input, held constant over the step; not mutated.
        h: step, s, finite and > 0.

    Returns:
        A new (n,) array x(t + h).

    Raises:
        ValueError: naming ``x`` (not a finite 1-D array) or ``h`` (not finite and > 0).
    """
    hh = _positive(h, "h")
    x0 = np.array(x, dtype=np.float64)
    if x0.ndim != 1 or not np.isfinite(x0).all():
        msg = f"x: expected a finite 1-D array, got shape {x0.shape}"
        raise ValueError(msg)
    u0 = np.array(u, dtype=np.float64)
    x0.setflags(write=False)
    u0.setflags(write=False)
    k1 = f(x0, u0)
    k2 = f(x0 + (0.5 * hh) * k1, u0)
    k3 = f(x0 + (0.5 * hh) * k2, u0)
    k4 = f(x0 + hh * k3, u0)
    return x0 + (hh / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)


def step_count(duration: float, h: float) -> tuple[int, float]:
    """(n, h_last): ``duration`` s covered by n - 1 steps of h and a last one of h_last in (0, h].

    A remainder shorter than 1e-6 h is folded into the last step (so h_last may exceed h by
    that much) rather than taken as a needless tiny step. duration 0 gives (0, 0.0).
    """
    d = _nonnegative(duration, "duration")
    hh = _positive(h, "h")
    if d == 0.0:
        return 0, 0.0
    n = max(1, math.ceil(d / hh - _REMAINDER_TOLERANCE))
    return n, d - (n - 1) * hh


def integrate(
    x: npt.ArrayLike,
    tau: npt.ArrayLike,
    params: VehicleParams | PlantModel,
    current: npt.ArrayLike,
    duration: float,
    *,
    h: float = DEFAULT_STEP,
    h_max: float = MAX_STEP,
) -> Vec:
    """Advance the plant by ``duration`` s with tau held, in fixed RK4 steps of ``h``.

    Args:
        x: state [p_n (NED, m), q (unit, body to NED), nu (body, m/s, rad/s)], (13,).
        tau: body-frame wrench, N and N m, (6,), zero-order held over the whole call.
        params: the vehicle (VehicleParams, its PlantModel cached) or a PlantModel.
        current: constant irrotational ocean current v_c^n, NED, m/s, (3,).
        duration: time to advance, s, >= 0; need not be a multiple of h (the last step is
            shortened to land on it).
        h: internal step, s, 0 < h <= h_max.
        h_max: largest accepted h, s (a guard against accidentally coarse steps).

    Returns:
        A new (13,) state at t + duration; q is renormalised after every step (and on entry).

    Raises:
        ValueError: naming ``x``, ``tau``, ``current``, ``params``, ``duration``, ``h`` or
            ``h_max`` on a wrong shape or type, a non-finite value, a quaternion x[3:7] far from
            unit norm, a negative duration, or h outside (0, h_max].
    """
    s0 = as_vector(x, STATE_SIZE, "x")
    s0[Q] = check_unit_quaternion(s0[Q], "x[3:7] (q)")
    t = as_vector(tau, 6, "tau")
    c = as_vector(current, 3, "current")
    limit = _positive(h_max, "h_max")
    hh = _positive(h, "h")
    if hh > limit:
        msg = f"h: expected a step of at most h_max = {limit} s, got {hh} s"
        raise ValueError(msg)
    n, h_last = step_count(duration, hh)
    model = plant_model(params)
    return kernel.rk4_period(s0, np.array(t), np.array(c), model.kernel_constants, n, hh, h_last)


class PeriodStepper:
    """``integrate`` for a service loop: checked once at construction, plain floats per call.

    Advances the plant by one fixed ``period`` (s) per :meth:`advance` with the same RK4 steps
    as ``integrate(x, tau, params, current, period, h=h)``, bit for bit.
    """

    __slots__ = ("_K", "_c", "_h", "_h_last", "_n")

    def __init__(self, params: VehicleParams | PlantModel, current: npt.ArrayLike, period: float,
                 *, h: float = DEFAULT_STEP, h_max: float = MAX_STEP) -> None:  # fmt: skip
        c = as_vector(current, 3, "current")
        hh = _positive(h, "h")
        if hh > _positive(h_max, "h_max"):
            msg = f"h: expected a step of at most h_max = {h_max} s, got {hh} s"
            raise ValueError(msg)
        self._n, self._h_last = step_count(period, hh)
        self._h = hh
        self._c = np.array(c)
        self._K = plant_model(params).kernel_constants
        kernel.warm()  # load the compiled kernel now, not in a service's first period

    def lockstep_constants(self, tau_min: npt.ArrayLike, tau_max: npt.ArrayLike) -> tuple[Vec, Vec]:
        """(L, K) for ``kernel.lockstep_period``: this stepper's period with the wrench clipped
        to [tau_min, tau_max] (6,, N and N m), and the plant's constants."""
        lo, hi = as_vector(tau_min, 6, "tau_min"), as_vector(tau_max, 6, "tau_max")
        return kernel.lockstep_constants(self._c, lo, hi, self._n, self._h, self._h_last), self._K

    def advance(self, x: Sequence[float] | Vec, tau: Sequence[float] | Vec) -> list[float]:
        """The state one period later as 13 new floats. ``x`` (13 floats, |q| = 1) and ``tau``
        (6 finite floats, body frame N and N m) are trusted: the caller checked them (decoders
        do)."""
        out: list[float] = kernel.rk4_period(np.array(x), np.array(tau), self._c, self._K,
                                             self._n, self._h, self._h_last).tolist()  # fmt: skip
        return out


def _positive(value: float, name: str) -> float:
    v = _number(value, name)
    if not v > 0.0:
        msg = f"{name}: expected a finite number > 0, got {value!r}"
        raise ValueError(msg)
    return v


def _nonnegative(value: float, name: str) -> float:
    v = _number(value, name)
    if v < 0.0:
        msg = f"{name}: expected a finite number >= 0, got {value!r}"
        raise ValueError(msg)
    return v


def _number(value: object, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        msg = f"{name}: expected a finite number, got {type(value).__name__} {value!r:.40}"
        raise ValueError(msg)
    v = float(value)
    if not math.isfinite(v):
        msg = f"{name}: expected a finite number, got {value!r}"
        raise ValueError(msg)
    return v
