"""The controller's per-message logic, without transport: what dp-service does with each message.

dp-service wraps this in Zenoh; ``hil replay`` drives the very same object from a recording, so a
replay reproduces the live run exactly (dt from stamps, the setpoint schedule, holding the first
pose, answering a re-sent state with the same wrench, resets).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from dp_service.controller import ControllerConfig, Diagnostics, Estimates, step
from interfaces.arrays import Vec
from interfaces.messages import ControllerStatus, RejectCounter, Setpoint, VehicleState, Wrench
from interfaces.scenario import SetpointStep

__all__ = ["ControllerLoop", "LoopSettings", "StepOutput"]

log = logging.getLogger("dp-service")


@dataclass(frozen=True, slots=True)
class LoopSettings:
    """How the loop turns stamps into dt and when scheduled setpoints apply.

    Attributes:
        rate_hz: nominal state rate, Hz; the first step uses dt = 1 / rate_hz.
        dt_min_factor, dt_max_factor: dt from stamps is clamped to [f_min, f_max] / rate_hz.
        schedule: setpoint steps; t in s after the first state's stamp.
    """

    rate_hz: float = 100.0
    dt_min_factor: float = 0.2
    dt_max_factor: float = 5.0
    schedule: tuple[SetpointStep, ...] = ()


@dataclass(frozen=True, slots=True)
class StepOutput:
    """The answer to one state: the wrench message, and (for a new state) the diagnostics."""

    wrench: Wrench
    diagnostics: Diagnostics | None
    dt: float


@dataclass
class ControllerLoop:
    """Mutable shell state around the pure ``step``; not thread-safe (the service holds a lock)."""

    controller: ControllerConfig
    settings: LoopSettings = field(default_factory=LoopSettings)
    rejects: RejectCounter = field(default_factory=RejectCounter)
    estimates: Estimates = field(default_factory=Estimates.zero)
    eta_d: Vec | None = None
    steps: int = 0
    _schedule: list[SetpointStep] = field(default_factory=list)
    _t0_ns: int | None = None
    _last_stamp: int | None = None
    _last: StepOutput | None = None

    def __post_init__(self) -> None:
        self._schedule = list(self.settings.schedule)

    def reset(self) -> None:
        """Zero Theta_hat and tau_d_hat."""
        self.estimates = Estimates.zero()

    def on_setpoint(self, sp: Setpoint) -> None:
        """An operator's setpoint: applies at once and cancels what is left of the schedule."""
        self.eta_d = sp.eta_d
        if self._schedule:
            log.info("setpoint received: %d remaining scheduled steps dropped", len(self._schedule))
            self._schedule.clear()
        log.info("new setpoint: %s", np.round(sp.eta_d, 4).tolist())

    def on_state(self, st: VehicleState) -> StepOutput | None:
        """Answer one state; None (and a counted rejection) for a stamp that goes backwards."""
        stamp = st.stamp_ns
        if self._last_stamp is not None and stamp <= self._last_stamp:
            if stamp == self._last_stamp and self._last is not None:
                return StepOutput(self._last.wrench, None, 0.0)  # a re-sent state: same answer
            self.rejects.add("stamp_not_increasing")
            log.warning("rejected state: stamp %d is not after %d", stamp, self._last_stamp)
            return None
        s = self.settings
        nominal = 1.0 / s.rate_hz
        if self._last_stamp is None:
            self._t0_ns = stamp
            dt = nominal
        else:
            dt = (stamp - self._last_stamp) / 1e9
            dt = min(max(dt, s.dt_min_factor * nominal), s.dt_max_factor * nominal)
        t_rel = (stamp - (self._t0_ns or 0)) / 1e9
        while self._schedule and self._schedule[0].t <= t_rel + 1e-9:
            self.eta_d = self._schedule.pop(0).eta_d
            log.info("scheduled setpoint at t=%.3f s: %s", t_rel, np.round(self.eta_d, 4).tolist())
        if self.eta_d is None:
            self.eta_d = st.eta.copy()
            log.info("no setpoint: holding the current pose %s", np.round(st.eta, 4).tolist())
        tau, self.estimates, diag = step(self.controller, self.estimates, st.eta, st.nu, self.eta_d, dt)
        out = StepOutput(Wrench(stamp_ns=stamp, tau=tau), diag, dt)
        self._last_stamp = stamp
        self._last = out
        self.steps += 1
        return out

    def status(self, stamp_ns: int, diag: Diagnostics, compute_ns: int) -> ControllerStatus:
        """The status message after a step."""
        reasons, counts = self.rejects.as_lists()
        return ControllerStatus(
            stamp_ns=stamp_ns, z1=diag.z1, z2=diag.z2, lyapunov_v=diag.V, eta_e=diag.eta_e,
            theta_hat=self.estimates.theta_hat, tau_d_hat=self.estimates.tau_d_hat,
            tau_unsaturated=diag.tau_unsaturated, saturated=tuple(bool(b) for b in diag.saturated),
            projected=bool(diag.projected),
            adaptation_frozen=tuple(bool(b) for b in diag.adaptation_frozen),
            singular=bool(diag.singular), compute_time_ns=compute_ns, steps=self.steps,
            rejected_total=self.rejects.total, reject_reasons=tuple(reasons),
            reject_counts=tuple(counts), has_setpoint=self.eta_d is not None,
        )  # fmt: skip
