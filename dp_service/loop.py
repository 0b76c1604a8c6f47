"""The controller's per-message logic, without transport: what dp-service does with each message.

dp-service wraps this in Zenoh; ``hil replay`` drives the very same object from a recording, so a
replay reproduces the live run exactly (dt from stamps, the setpoint schedule, holding the first
pose, answering a re-sent state with the same wrench, resets).
"""

from __future__ import annotations

import logging
import math
import struct
import tomllib
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dp_service import kernel
from dp_service.controller import ControllerConfig, Diagnostics, Estimates, diagnostics, law_outputs
from dp_service.controller import _normalised as normalised_pose
from dp_service.predictor import predict, predictor_periods
from interfaces.arrays import Vec
from interfaces.errors import ConfigError, EncodingError
from interfaces.messages import (
    BridgeStatus,
    ControllerInput,
    ControllerStatus,
    RejectCounter,
    Setpoint,
    VehicleState,
    Wrench,
    pack_status,
    pack_wrench,
    unpack_state,
)
from interfaces.validation import QUAT_NORM_TOLERANCE
from physics.scenario import SetpointStep, due_steps, is_due
from runtime.wirekernel import ODOMETRY_SIZE

__all__ = ["ControllerLoop", "LoopSettings", "SetpointLimits", "StepOutput"]

log = logging.getLogger("dp-service")

_SEC_NANOSEC = struct.Struct("<iI").unpack_from  # header.stamp, after the CDR header
_N_OUT = kernel.N_OUT  # the loop's state: the law's outputs, then its constants (kernel.LOOP)


@dataclass(frozen=True, slots=True)
class SetpointLimits:
    """Bounds a setpoint must satisfy, or it is refused (logged and counted). None: no bound.

    Attributes:
        z_min, z_max: depth range, NED z, m (positive down).
        radius_max: largest horizontal distance from the NED origin, m.
        tilt_max_deg: largest angle between the body z axis and the vertical, deg (90 deg
            pitch is a tilt of 90 deg).
    """

    z_min: float | None = None
    z_max: float | None = None
    radius_max: float | None = None
    tilt_max_deg: float | None = None

    def violation(self, eta_d: Vec) -> str | None:
        """Why ``eta_d`` is out of bounds, or None when it is inside."""
        z = float(eta_d[2])
        if self.z_min is not None and z < self.z_min:
            return f"depth z = {z:g} m is above z_min = {self.z_min:g} m"
        if self.z_max is not None and z > self.z_max:
            return f"depth z = {z:g} m is below z_max = {self.z_max:g} m"
        r = math.hypot(float(eta_d[0]), float(eta_d[1]))
        if self.radius_max is not None and r > self.radius_max:
            return f"horizontal distance {r:g} m exceeds radius_max = {self.radius_max:g} m"
        if self.tilt_max_deg is not None:
            _, qx, qy, _ = (float(c) for c in eta_d[3:])
            cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy)  # R[2, 2]: body z against NED z
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, cos_tilt))))
            if tilt > self.tilt_max_deg + 1e-9:
                return f"tilt {tilt:.1f} deg exceeds tilt_max_deg = {self.tilt_max_deg:g} deg"
        return None

    @classmethod
    def from_toml(cls, path: str | Path) -> SetpointLimits:
        """The ``[setpoint_limits]`` table of a controller config file (absent: no limits)."""
        with Path(path).open("rb") as f:
            table = tomllib.load(f).get("setpoint_limits", {})
        if not isinstance(table, dict):
            msg = f"{path}: [setpoint_limits]: expected a table, got {table!r}"
            raise ConfigError(msg)
        known = {"z_min", "z_max", "radius_max", "tilt_max_deg"}
        for key, v in table.items():
            if key not in known:
                msg = (
                    f"{path}: [setpoint_limits] {key}: unknown key "
                    f"(expected one of {sorted(known)})"
                )
                raise ConfigError(msg)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                msg = f"{path}: [setpoint_limits] {key}: expected a finite number, got {v!r}"
                raise ConfigError(msg)
        lim = cls(**{k: float(v) for k, v in table.items()})
        if lim.z_min is not None and lim.z_max is not None and lim.z_min >= lim.z_max:
            msg = (
                f"{path}: [setpoint_limits] z_min: expected z_min < z_max = {lim.z_max}, "
                f"got {lim.z_min}"
            )
            raise ConfigError(msg)
        for key in ("radius_max", "tilt_max_deg"):
            v = getattr(lim, key)
            if v is not None and v <= 0:
                msg = f"{path}: [setpoint_limits] {key}: expected a value > 0, got {v}"
                raise ConfigError(msg)
        return lim


@dataclass(frozen=True, slots=True)
class LoopSettings:
    """How the loop turns stamps into dt, what it accepts, and when scheduled setpoints apply.

    Attributes:
        rate_hz: nominal state rate, Hz; the first step uses dt = 1 / rate_hz.
        dt_min_factor, dt_max_factor: dt from stamps is clamped to [f_min, f_max] / rate_hz.
        schedule: setpoint steps; t in s after the first state's stamp.
        setpoint_limits: bounds a setpoint must satisfy.
        max_stamp_jump_s: a forward jump longer than this is a restart of the timeline (the
            scenario time goes on from where it was); a shorter one a gap (it counts).
        max_gap_periods: a forward jump of more than this many nominal periods is a new
            timeline, followed only on evidence (see ``ControllerLoop``); a shorter one is a late
            state (dt clamped to ``dt_max_factor`` periods).
        resync_after: how many states in a row a new timeline needs (see ``ControllerLoop``).
        max_position_m, max_speed, max_rate: a state beyond these (|p| m, |v| m/s, |omega|
            rad/s) is implausible and rejected.
        resume_reset_after_s: the estimates are zeroed when the bridge drives the vehicle again
            after not driving it for at least this long, s (see ``on_bridge_status``).
    """

    rate_hz: float = 100.0
    dt_min_factor: float = 0.2
    dt_max_factor: float = 5.0
    schedule: tuple[SetpointStep, ...] = ()
    setpoint_limits: SetpointLimits = field(default_factory=SetpointLimits)
    max_stamp_jump_s: float = 10.0
    max_gap_periods: float = 100.0
    resync_after: int = 3
    max_position_m: float = 1.0e4
    max_speed: float = 20.0
    max_rate: float = 20.0
    resume_reset_after_s: float = 1.0

    def __post_init__(self) -> None:
        for sp in self.schedule:
            why = self.setpoint_limits.violation(sp.eta_d)
            if why is not None:
                msg = f"scheduled setpoint at t = {sp.t:g} s is out of bounds: {why}"
                raise ConfigError(msg)


@dataclass(frozen=True, slots=True)
class StepOutput:
    """The answer to one state: the wrench message, and (for a new state) the diagnostics."""

    wrench: Wrench
    diagnostics: Diagnostics | None
    dt: float


@dataclass
class ControllerLoop:
    """Mutable shell state around the pure step; not thread-safe (the service holds a lock).

    ``answer_payload`` is dp-service's hot path (an Odometry payload in, the WrenchStamped
    payload out), ``answer`` the same on plain floats (what ``hil replay`` calls), and
    ``on_state`` the same with messages. The numbers the law carries from one step to the next
    (the estimates, the last outputs, eta_d) live in one array, ``_S``, in the layout of
    ``kernel.answer_odometry``: the usual state is answered in that one compiled call, and the
    rest (the first state, a re-sent one, a scheduled setpoint, anything rejected) by
    ``answer``, with the same results bit for bit.

    Timeline: a state stamped after the last one by more than zero and at most the gap bound
    (``max_gap_periods / rate_hz``, 1 s at 100 Hz; a lockstep plant steps one period, a realtime
    one more when it was starved: on a loaded machine, stalls of 0.2-0.5 s happen) continues
    it. Any other stamp, a step back or a longer forward jump, starts a new timeline, and a new
    timeline needs the evidence a new plant gives: the source's liveliness
    (``on_source_liveliness``, from the service) and ``resync_after`` states in a row that agree
    with each other (each within [0, gap bound] of the one before: a lockstep plant re-sends
    its state until it is answered).
    Until then each of them is rejected (``stamp_not_increasing`` or ``stamp_jump``) and the
    schedule does not move; the state that completes the evidence is answered with the nominal
    dt. A step back, or a jump beyond ``max_stamp_jump_s``, is a restart: scenario time goes on
    from where it was. A shorter forward jump is a gap (a plant that was stopped): it counts.
    Without liveliness input (``hil replay``) the source counts as live.
    """

    controller: ControllerConfig
    settings: LoopSettings = field(default_factory=LoopSettings)
    rejects: RejectCounter = field(default_factory=RejectCounter)
    eta_d: Vec | None = None
    steps: int = 0
    last_rejection: str = ""
    fresh: bool = False
    """True when the last accepted state was a new one, False when it was a re-sent state."""
    last_dt: float = 0.0
    """The dt of the last new step, s."""
    _schedule: list[SetpointStep] = field(default_factory=list)
    _t0_ns: int | None = None
    _last_stamp: int | None = None
    _rejected_run: list[int] = field(default_factory=list)
    _t_rel: float = 0.0
    _estimates: Estimates | None = None
    _wrench: Wrench | None = None
    _S: Vec = field(default_factory=lambda: np.zeros(kernel.LOOP_SIZE))
    _max_jump_ns: float = 0.0
    _dt_min: float = 0.0
    _dt_max: float = 0.0
    _stepped: bool = False  # the compiled path runs only after a first step by ``answer``
    _driving: bool | None = None  # does the bridge drive the vehicle? None: no status yet
    _idle_since_ns: int | None = None  # the stamp of the status that said it no longer did
    _bridge_stamp_ns: int | None = None  # the last bridge status's stamp
    _source_live: bool = True  # does the state source have its liveliness token?
    _gap_ns: float = 0.0  # the gap bound: the longest step that continues the timeline, ns
    _sent: deque[Vec] = field(default_factory=deque)  # the delay guard's last wrenches sent
    _n_pred: int = 0  # the delay guard's horizon, periods (0: off)

    def __post_init__(self) -> None:
        kernel.warm()  # load the compiled law now, not on the first state
        self._schedule = list(self.settings.schedule)
        s = self.settings
        nominal = 1.0 / s.rate_hz
        self._dt_min, self._dt_max = s.dt_min_factor * nominal, s.dt_max_factor * nominal
        self._max_jump_ns = s.max_stamp_jump_s * 1e9
        self._gap_ns = min(s.max_gap_periods * nominal * 1e9, self._max_jump_ns)
        S = np.zeros(kernel.LOOP_SIZE)
        S[kernel.ETA_D.start + 3] = 1.0  # eta_d's qw, until there is one (read only once there is)
        S[kernel.MAX_POSITION_SQ] = s.max_position_m**2
        S[kernel.MAX_SPEED_SQ] = s.max_speed**2
        S[kernel.MAX_RATE_SQ] = s.max_rate**2
        S[kernel.QUAT_TOLERANCE] = QUAT_NORM_TOLERANCE
        self._S = S
        self._n_pred = predictor_periods(self.controller.predictor_delay, s.rate_hz)
        self._sent = deque([np.zeros(6)] * self._n_pred, maxlen=self._n_pred or 1)
        if self.eta_d is not None:
            self._set_eta_d(self.eta_d)

    @property
    def last_stamp(self) -> int | None:
        """The stamp of the last new state answered, ns (None before the first)."""
        return self._last_stamp

    @property
    def estimates(self) -> Estimates:
        """Theta_hat and tau_d_hat now (one object until the next step)."""
        if self._estimates is None:
            self._estimates = Estimates(self._S[kernel.THETA], self._S[kernel.TAU_D])
        return self._estimates

    @estimates.setter
    def estimates(self, value: Estimates) -> None:
        S = self._S.copy()  # a new array: the state is replaced, never changed in place
        S[kernel.THETA], S[kernel.TAU_D] = value.theta_hat, value.tau_d_hat
        self._S = S
        self._estimates = value

    def reset(self) -> None:
        """Zero Theta_hat and tau_d_hat."""
        self.estimates = Estimates.zero()

    def on_source_liveliness(self, live: bool) -> None:
        """Whether the state source the service follows has its liveliness token now: a new
        timeline is followed only while it does (see the class docstring)."""
        self._source_live = live

    def on_new_source(self) -> None:
        """The service follows another state source: what the old one sent is no evidence for
        the new one's timeline."""
        self._rejected_run.clear()

    @property
    def driving(self) -> bool | None:
        """Whether the bridge's last status said it drives the vehicle (None: no status yet)."""
        return self._driving

    def on_bridge_status(self, status: BridgeStatus) -> str | None:
        """Follow whether the bridge drives the vehicle; reset the estimates when it does again.

        The vehicle is driven when the bridge's output is active, the vehicle armed and the
        bridge not in a dry run. While it is not, no wrench acts on it, so Theta_hat and tau_d_hat
        (docs/control-law.md, the adaptive extension) integrate errors that no thrust can remove
        and would kick the vehicle the moment it is driven again. So when it is driven again after
        at least ``settings.resume_reset_after_s`` (by the statuses' stamps) the estimates are
        zeroed; a shorter gap (a late wrench) keeps what was learnt. Returns why they were reset,
        or None.
        """
        driving = status.output == "active" and status.armed and not status.dry_run
        was, self._driving = self._driving, driving
        last, self._bridge_stamp_ns = self._bridge_stamp_ns, status.stamp_ns
        if last is not None and status.stamp_ns < last:
            # another bridge, on another clock: how long the vehicle went undriven is unknown
            was, self._idle_since_ns = False, None
        if not driving:
            if was is not False:
                self._idle_since_ns = status.stamp_ns
            return None
        if was is not False:
            return None
        if self._idle_since_ns is None:
            self.reset()
            return "a new bridge drives the vehicle (its clock restarted)"
        idle_ns = status.stamp_ns - self._idle_since_ns
        if idle_ns >= self.settings.resume_reset_after_s * 1e9:
            self.reset()
            return f"the bridge drives the vehicle again after {idle_ns / 1e9:.1f} s"
        return None

    @staticmethod
    def not_driving_reason(status: BridgeStatus) -> str:
        """Why a bridge status says the vehicle is not driven, in words for a log."""
        if status.dry_run:
            return "dry run"
        if not status.armed:
            return "disarmed"
        return f"output {status.output}" + (f" ({status.reason})" if status.reason else "")

    def _set_eta_d(self, eta_d: Vec) -> None:
        S = self._S.copy()
        S[kernel.ETA_D] = normalised_pose(eta_d.tolist())  # as step_values normalises it
        self.eta_d, self._S = eta_d, S

    def on_setpoint(self, sp: Setpoint) -> str | None:
        """An operator's setpoint: applies at once and cancels what is left of the schedule.

        Returns None when taken, or why it was refused (out of the configured bounds; counted).
        """
        why = self.settings.setpoint_limits.violation(sp.eta_d)
        if why is not None:
            self.rejects.add("setpoint_out_of_bounds")
            return why
        self._set_eta_d(sp.eta_d)
        if self._schedule:
            log.info("setpoint received: %d remaining scheduled steps dropped", len(self._schedule))
            self._schedule.clear()
        return None

    def apply_input(self, kind: int, payload: bytes) -> str | None:
        """Apply one input as dp-service does (``ControllerInput`` kind and payload): a setpoint,
        a reset or a bridge status. Returns what ``on_setpoint`` or ``on_bridge_status`` return
        (None for a reset); a payload that does not decode is counted and changes nothing.
        """
        try:
            if kind == ControllerInput.SETPOINT:
                return self.on_setpoint(Setpoint.from_bytes(payload))
            if kind == ControllerInput.BRIDGE_STATUS:
                return self.on_bridge_status(BridgeStatus.from_bytes(payload))
        except EncodingError as e:
            self.rejects.add(e.reason)
            return None
        self.reset()
        return None

    def on_state(self, st: VehicleState) -> StepOutput | None:
        """Answer one state; None when it is rejected (counted under ``rejects``, reason in
        ``last_rejection``)."""
        tau = self.answer(st.stamp_ns, st.eta.tolist(), st.nu.tolist())
        if tau is None:
            return None
        if not self.fresh:
            return StepOutput(self._last_wrench(st.stamp_ns), None, 0.0)  # a re-sent state
        return StepOutput(self._last_wrench(st.stamp_ns), self.diagnostics(), self.last_dt)

    def _last_wrench(self, stamp: int) -> Wrench:
        if self._wrench is None or self._wrench.stamp_ns != stamp:
            self._wrench = Wrench(stamp_ns=stamp, tau=self._S[kernel.TAU])
        return self._wrench

    def answer_payload(self, data: bytes) -> bytes | None:
        """The WrenchStamped payload answering an Odometry payload, stamped as it; None when
        the state is rejected (counted under ``rejects``, reason in ``last_rejection``).

        The same answer as ``answer`` on the decoded state, bit for bit: a new state in the
        usual layout, on the current timeline and with no scheduled setpoint due, in one call
        (``kernel.answer_odometry``); the rest through ``unpack_state`` and ``answer``.
        """
        last = self._last_stamp
        if (last is not None and len(data) == ODOMETRY_SIZE and not self._rejected_run
                and not self._n_pred):  # fmt: skip
            sec, nanosec = _SEC_NANOSEC(data, 4)
            stamp = sec * 1_000_000_000 + nanosec
            jump = stamp - last
            if 0 < jump <= self._gap_ns:
                t_rel = (stamp - (self._t0_ns or 0)) / 1e9
                sched = self._schedule
                if not is_due(sched, t_rel):
                    dt = min(max(jump / 1e9, self._dt_min), self._dt_max)
                    P, off = self.controller._kernel
                    S, payload = kernel.answer_odometry(data, P, off, self._S, dt)
                    if payload.size:
                        self._t_rel = t_rel
                        self._took_step(S, stamp, dt)
                        return payload.tobytes()
        try:
            stamp, eta, nu = unpack_state(data)
        except EncodingError as e:
            self.rejects.add(e.reason)
            self.last_rejection = str(e)
            return None
        tau = self.answer(stamp, eta, nu)
        return None if tau is None else pack_wrench(stamp, tau)

    def answer(self, stamp: int, eta: list[float], nu: list[float]) -> list[float] | None:
        """The wrench for one state, as 6 floats (a list the caller must not change); None when
        the state is rejected (counted, reason in ``last_rejection``).

        eta (7) and nu (6) are checked floats, as ``interfaces.messages.unpack_state`` returns
        them. A re-sent state (the same stamp) gets the same wrench and ``fresh`` is False.
        """
        s = self.settings
        implausible = self._implausible(eta, nu)
        if implausible is not None:
            self._reject("implausible_state", implausible)
            return None
        if self._last_stamp is not None:
            if stamp == self._last_stamp:
                self.fresh = False
                resent: list[float] = self._S[kernel.TAU].tolist()
                return resent
            jump = stamp - self._last_stamp
            if jump <= 0 or jump > self._gap_ns:
                if not self._resync(stamp):
                    reason = "stamp_not_increasing" if jump <= 0 else "stamp_jump"
                    self._reject(reason, f"stamp {stamp} ns after {self._last_stamp} ns")
                    return None
                if jump <= 0 or jump > self._max_jump_ns:
                    log.warning("the state timeline restarted (stamp %d ns after %d ns; a "
                                "restarted vehicle side?): following it", stamp,
                                self._last_stamp)  # fmt: skip
                    self._t0_ns = stamp - round(self._t_rel * 1e9)  # scenario time goes on
                else:
                    log.warning("the state timeline jumped %.3f s ahead (a stopped vehicle "
                                "side?): following it", jump / 1e9)  # fmt: skip
                self._last_stamp = None
        if self._rejected_run:
            self._rejected_run.clear()
        if self._last_stamp is None:
            if self._t0_ns is None:
                self._t0_ns = stamp
            dt = 1.0 / s.rate_hz
        else:
            dt = min(max((stamp - self._last_stamp) / 1e9, self._dt_min), self._dt_max)
        t_rel = self._t_rel = (stamp - (self._t0_ns or 0)) / 1e9
        for step in due_steps(self._schedule, t_rel):
            scheduled = step.eta_d
            self._set_eta_d(scheduled)
            log.info("scheduled setpoint at t=%.3f s: %s", t_rel, np.round(scheduled, 4).tolist())
        if self.eta_d is None:
            hold = np.array(eta)
            hold.setflags(write=False)
            self._set_eta_d(hold)
            log.info("no setpoint: holding the current pose %s", [round(v, 4) for v in eta])
        S = self._S  # the law's inputs as kernel.answer_odometry builds them from the payload
        if self._n_pred:
            eta, nu = self._predicted(stamp, eta, nu)
        o = law_outputs(self.controller, S[kernel.ESTIMATES].tolist(), normalised_pose(eta), nu,
                        S[kernel.ETA_D].tolist(), dt)  # fmt: skip
        S = np.concatenate([o, S[_N_OUT:]])
        tau: list[float] = S[kernel.TAU].tolist()
        if self._n_pred:
            self._sent.append(S[kernel.TAU].copy())
        self._stepped = True
        self._took_step(S, stamp, dt)
        return tau

    def _predicted(self, stamp: int, eta: list[float],
                   nu: list[float]) -> tuple[list[float], list[float]]:  # fmt: skip
        """The delay guard (``dp_service.predictor``): the state ``predictor_delay`` after the
        measured one under the wrenches already sent; the periods since the last state answered
        that brought no state held the last wrench."""
        period_ns = 1e9 / self.settings.rate_hz
        if self._last_stamp is not None:
            for _ in range(max(1, round((stamp - self._last_stamp) / period_ns)) - 1):
                self._sent.append(self._sent[-1])
        est = self._S[kernel.ESTIMATES]
        x = predict(self.controller.M, est[:12], est[12:], np.array(eta + nu), self._sent,
                    1.0 / self.settings.rate_hz)  # fmt: skip
        out: list[float] = x.tolist()
        return out[:7], out[7:]

    def _took_step(self, S: Vec, stamp: int, dt: float) -> None:
        """A new state answered by either path: its law outputs and the step's bookkeeping."""
        self._S = S
        self._estimates = None
        self._last_stamp = stamp
        self.last_dt = dt
        self.fresh = True
        self.steps += 1

    def run_start(self) -> tuple[Vec, int, int, float, float, float, float] | None:
        """Where a compiled run of usual steps (``recordings.replay_kernel.answer_run``) starts:
        (S, last stamp ns, timeline origin ns, gap bound ns, dt_min s, dt_max s, the next
        scheduled setpoint's time s or inf); None when the next state needs ``answer`` (no step
        yet, a new timeline pending, or the delay guard on)."""
        if (self._last_stamp is None or self._t0_ns is None or self.eta_d is None
                or self._rejected_run or self._n_pred):  # fmt: skip
            return None
        t_next = self._schedule[0].t if self._schedule else math.inf
        return (self._S, self._last_stamp, self._t0_ns, self._gap_ns, self._dt_min, self._dt_max,
                t_next)  # fmt: skip

    def took_run(self, S: Vec, stamp: int, steps: int, dt: float, t_rel: float,
                 fresh: bool) -> None:  # fmt: skip
        """The states of a compiled run were answered: S after the last, the last new state's
        stamp, dt and scenario time, the step count, and whether the last state was new (a run
        of re-sent states only changes ``fresh``)."""
        if steps != self.steps:
            self._took_step(S, stamp, dt)
            self.steps, self._t_rel = steps, t_rel
        self.fresh = fresh

    def diagnostics(self) -> Diagnostics:
        """The named signals of the last new step (new arrays each call)."""
        if not self._stepped:
            msg = "no step yet: diagnostics exist after the first answered state"
            raise RuntimeError(msg)
        c = self.controller
        o = self._S[:_N_OUT].tolist()
        return diagnostics((o, c.tau_min is not None, c.freeze_on_saturation))

    def _reject(self, reason: str, detail: str) -> None:
        """Count a rejected state and remember why (the service logs it)."""
        self.rejects.add(reason)
        self.last_rejection = f"{reason}: {detail}"
        return None

    def _resync(self, stamp: int) -> bool:
        """True once ``resync_after`` stamps in a row off the timeline form a consistent one
        (each within [0, gap bound] of the one before) while the source is live."""
        run = self._rejected_run
        # non-decreasing: a lockstep plant re-sends its first state until it is answered
        if run and not 0 <= stamp - run[-1] <= self._gap_ns:
            run.clear()
        run.append(stamp)
        if len(run) > self.settings.resync_after:  # a source that is not live: the last ones
            del run[0]
        if self._source_live and len(run) >= self.settings.resync_after:
            run.clear()
            return True
        return False

    def _implausible(self, eta: list[float], nu: list[float]) -> str | None:
        s = self.settings
        x, y, z = eta[0], eta[1], eta[2]
        u, v, w, p, q, r = nu
        # squared norms against squared bounds (an overflow to inf is beyond any bound too)
        if (x * x + y * y + z * z <= s.max_position_m**2 and u * u + v * v + w * w <= s.max_speed**2
                and p * p + q * q + r * r <= s.max_rate**2):  # fmt: skip
            return None
        p, v, w = math.hypot(*eta[:3]), math.hypot(*nu[:3]), math.hypot(*nu[3:])  # no overflow
        if p > s.max_position_m:
            return f"|p| = {p:.3g} m > {s.max_position_m:g} m"
        if v > s.max_speed:
            return f"|v| = {v:.3g} m/s > {s.max_speed:g} m/s"
        if w > s.max_rate:
            return f"|omega| = {w:.3g} rad/s > {s.max_rate:g} rad/s"
        return None

    def status_payload(self, compute_ns: int) -> bytes:
        """``status(last_stamp, diagnostics(), compute_ns).to_bytes()``, byte for byte, from the
        last step's outputs without building the message (dp-service's status)."""
        if self._last_stamp is None or not self._stepped:
            msg = "no step yet: a status exists after the first answered state"
            raise RuntimeError(msg)
        k = kernel
        o = self._S[:_N_OUT].tolist()
        c = self.controller
        sat = [v != 0.0 for v in o[k.SATURATED]] if c.tau_min is not None else [False] * 6
        frozen = [v != 0.0 for v in o[k.FROZEN]] if c.freeze_on_saturation else [False] * 6
        floats = [*o[k.Z1], *o[k.Z2], o[k.V1] + o[k.V2], o[k.ETA_E], *o[k.ESTIMATES], *o[k.TAU_U]]
        reasons, counts = self.rejects.as_lists()
        return pack_status(self._last_stamp, floats,
                           [*sat, o[k.PROJECTED] != 0.0, *frozen, o[k.SINGULAR] != 0.0],
                           (compute_ns, self.steps, self.rejects.total), tuple(reasons),
                           tuple(counts), self.eta_d is not None)  # fmt: skip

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
