"""What the thrusters give of a commanded wrench: per-axis limits, or thruster by thruster.

Two models, chosen by the scenario's ``[actuation]`` table and used by both plant-service and the
in-process loop (``hil.sim``), one control period at a time (the wrench is held over a period):

- ``axis`` (the default): each axis of tau clipped to the vehicle's [tau_min, tau_max].
- ``thrusters``: tau allocated over the vehicle's thrusters by the rule the bridge uses on the
  vehicle (``physics.allocation``), each force clipped to its T200 range [f_min, f_max], and
  each thruster's force lagging its command by a first-order motor lag
  T_m f_dot = f_cmd - f (``motor_time_constant`` T_m, s; 0: no lag). Over a period T with f_cmd
  held the force is f(t) = f_cmd + (f_0 - f_cmd) e^(-t / T_m); the wrench applied over the period
  is B times its mean, f_cmd + (f_0 - f_cmd) (T_m / T) (1 - e^(-T / T_m)), so the impulse the
  vehicle gets is exact, and the force at the period's end carries over to the next.

Nothing here does I/O or reads a clock; ``Actuator.apply`` keeps the lag state and never changes
its argument.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from interfaces.arrays import Vec
from interfaces.errors import ConfigError
from physics.allocation import Allocator, allocate
from physics.vehicle import VehicleParams

__all__ = ["MODELS", "ActuationSpec", "Actuator", "actuation_from_dict"]

MODELS = ("axis", "thrusters")
MAX_TIME_CONSTANT_S = 10.0


@dataclass(frozen=True, slots=True)
class ActuationSpec:
    """The ``[actuation]`` table: ``model`` (``MODELS``) and ``motor_time_constant`` (s, >= 0,
    thrusters only)."""

    model: str = "axis"
    motor_time_constant: float = 0.0

    @property
    def per_axis(self) -> bool:
        return self.model == "axis"


class Actuator:
    """One run's thrusters (module docstring): ``apply`` once per control period, in order.

    Raises:
        ConfigError: ``thrusters`` for a vehicle without thruster geometry.
    """

    __slots__ = ("_B", "_alloc", "_decay", "_f", "_hi", "_lo", "_mean", "_per_axis")

    def __init__(self, spec: ActuationSpec, vehicle: VehicleParams, period: float) -> None:
        self._per_axis = spec.per_axis
        self._lo, self._hi = vehicle.tau_min, vehicle.tau_max
        self._alloc: Allocator | None = None
        self._B = vehicle.B_config
        self._decay, self._mean = 0.0, 0.0
        if not self._per_axis:
            self._alloc = Allocator.from_vehicle(vehicle)
            tm = spec.motor_time_constant
            if tm > 0.0:
                self._decay = math.exp(-period / tm)
                self._mean = tm / period * (1.0 - self._decay)
        self._f = np.zeros(self._B.shape[1])

    @property
    def forces(self) -> Vec:
        """Each thruster's force at the end of the last period, N (zeros with ``axis``)."""
        return self._f.copy()

    def apply(self, tau: Vec) -> tuple[Vec, bool]:
        """(the wrench applied over this period (6,), N and N m; whether a limit cut the
        command) for the commanded body wrench ``tau`` (6,)."""
        if self._per_axis:
            out = np.clip(tau, self._lo, self._hi)
            return out, not np.array_equal(out, tau)
        assert self._alloc is not None
        a = allocate(tau, self._alloc)
        f_cmd = np.clip(a.forces, self._alloc.f_min, self._alloc.f_max)
        f_mean = f_cmd + (self._f - f_cmd) * self._mean
        self._f = f_cmd + (self._f - f_cmd) * self._decay
        return self._B @ f_mean, bool(a.constrained)


def actuation_from_dict(d: object, path: str) -> ActuationSpec:
    """The ``[actuation]`` table; ConfigError names the file and the field."""
    if not isinstance(d, dict):
        msg = f"{path}: actuation: expected a table, got {d!r}"
        raise ConfigError(msg)
    t: dict[str, Any] = d
    for key in sorted(t):
        if key not in ("model", "motor_time_constant"):
            msg = (f"{path}: actuation.{key}: unknown key (expected one of model, "
                   f"motor_time_constant)")  # fmt: skip
            raise ConfigError(msg)
    model = t.get("model", "axis")
    if model not in MODELS:
        msg = f"{path}: actuation.model: expected one of {', '.join(MODELS)}, got {model!r}"
        raise ConfigError(msg)
    tm = t.get("motor_time_constant", 0.0)
    if (isinstance(tm, bool) or not isinstance(tm, int | float) or not math.isfinite(tm)
            or not 0.0 <= tm <= MAX_TIME_CONSTANT_S):  # fmt: skip
        msg = (f"{path}: actuation.motor_time_constant: expected a number of s in "
               f"[0, {MAX_TIME_CONSTANT_S:g}], got {tm!r}")  # fmt: skip
        raise ConfigError(msg)
    if tm and model == "axis":
        msg = (f"{path}: actuation.motor_time_constant: applies to model = 'thrusters' only "
               f"(model is 'axis')")  # fmt: skip
        raise ConfigError(msg)
    return ActuationSpec(model=model, motor_time_constant=float(tm))
