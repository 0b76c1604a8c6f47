"""Wrench -> actuator command (pure): the ``pilot`` and ``thrusters`` output mappers.

``pilot``: allocation -> the inverse of ArduSub's mixer and the T200 curve -> MANUAL_CONTROL
(+ RC override of channels 1, 2 where the firmware has no s, t); ``thrusters``: one PWM per RC
channel. Every outgoing value is checked against its limits before it can be sent
(``check_actuator_messages``)."""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Final, Protocol

import numpy as np

from bridge import pilot_kernel
from bridge.ardusub import (
    FORWARD,
    LATERAL,
    PITCH,
    PWM_RANGE,
    RC_CHANNEL_AXES,
    ROLL,
    THROTTLE,
    VECTORED_6DOF_FACTORS,
    YAW,
    Mixer,
    ardusub_sense,
)
from bridge.config import (
    OutputMode,
    OutputSettings,
    PilotTransport,
)
from bridge.joystick import (
    channel_offsets,
    manual_control_fields,
)
from bridge.mavlink_ids import (
    MANUAL_CONTROL_LIMITS,
    MC_EXTENSIONS_ST,
    RC_CHANNELS,
    RC_IGNORE,
)
from bridge.pilot_inverse import (
    PilotInverse,
)
from bridge.vehicle_setup import (
    VehicleSetup,
)
from interfaces.arrays import Vec, Vec6, as_vector
from interfaces.messages import ThrusterCommand
from physics.allocation import Allocator, allocate
from physics.t200 import PWM_NEUTRAL, T200Curve, t200_curve
from physics.vehicle import VehicleParams

__all__ = [
    "MAPPERS",
    "ActuatorCommand",
    "ActuatorMessage",
    "ManualControlOut",
    "Mapper",
    "PilotMapper",
    "RcOverrideOut",
    "ThrusterMapper",
    "check_actuator_messages",
    "make_mapper",
]


@dataclass(frozen=True, slots=True)
class ManualControlOut:
    """MANUAL_CONTROL x (forward), y (lateral), z (throttle, 500 neutral), r (yaw); s (pitch)
    and t (roll) with ``extensions`` = 3."""

    x: int
    y: int
    z: int
    r: int
    s: int = 0
    t: int = 0
    extensions: int = 0


@dataclass(frozen=True, slots=True)
class RcOverrideOut:
    """RC_CHANNELS_OVERRIDE channels 1..18 (us); RC_IGNORE leaves a channel alone."""

    channels: tuple[int, ...]


ActuatorMessage = ManualControlOut | RcOverrideOut


@dataclass(frozen=True, slots=True)
class ActuatorCommand:
    """The messages that realise one wrench, and what they give per the mixer and T200 model.

    Attributes:
        messages: what goes to the autopilot, in order.
        force: (n,) force along each thruster's e_i the command gives, N (vehicle-file order).
        pwm: (n,) the ESC pulse width of each thruster, us.
        tau_requested: (6,) the wrench asked for, body frame, N and N m.
        tau_achieved: (6,) B_config @ force, body frame, N and N m.
        saturated: (n,) the allocation put that thruster on one of its limits.
        neutral: the all-neutral command (no wrench).
    """

    messages: tuple[ActuatorMessage, ...]
    force: Vec
    pwm: Vec
    tau_requested: Vec6
    tau_achieved: Vec6
    saturated: tuple[bool, ...]
    neutral: bool = False

    def thruster_command(self, stamp_ns: int, *, dry_run: bool) -> ThrusterCommand:
        """The ThrusterCommand that records this command (stamp: the wrench's, or the state's)."""
        return ThrusterCommand(stamp_ns=stamp_ns, force=self.force, pwm=self.pwm,
                               tau_requested=self.tau_requested, tau_achieved=self.tau_achieved,
                               saturated=self.saturated, dry_run=dry_run)  # fmt: skip


class Mapper(Protocol):
    """Wrench -> actuator command for one output mode (pure; immutable after construction)."""

    @property
    def n_thrusters(self) -> int: ...

    def command(self, tau: Vec6) -> ActuatorCommand:
        """The command realising ``tau`` (6,), body frame N and N m; ValueError if not finite."""
        ...

    def neutral(self) -> ActuatorCommand:
        """The all-neutral command."""
        ...


def check_actuator_messages(
    messages: Sequence[ActuatorMessage], *, pwm_min: int = 1100, pwm_max: int = 1900
) -> None:
    """Raise ValueError unless every value is an int within its limits (the last gate).

    MANUAL_CONTROL x, y, r in -1000..1000 and z in 0..1000; RC override channels either
    RC_IGNORE or pwm_min..pwm_max us (0, "release to the radio", is never sent).
    """
    for m in messages:
        if isinstance(m, ManualControlOut):
            for name, (lo, hi) in MANUAL_CONTROL_LIMITS.items():
                v = getattr(m, name)
                if type(v) is not int or not lo <= v <= hi:
                    msg = f"MANUAL_CONTROL {name}: expected an int in {lo}..{hi}, got {v!r}"
                    raise ValueError(msg)
        elif isinstance(m, RcOverrideOut):
            if len(m.channels) != RC_CHANNELS:
                msg = (f"RC_CHANNELS_OVERRIDE: expected {RC_CHANNELS} channels, got "
                       f"{len(m.channels)}")  # fmt: skip
                raise ValueError(msg)
            for i, v in enumerate(m.channels, start=1):
                if type(v) is not int or not (v == RC_IGNORE or pwm_min <= v <= pwm_max):
                    msg = (f"RC_CHANNELS_OVERRIDE channel {i}: expected an int in {pwm_min}.."
                           f"{pwm_max} us or {RC_IGNORE} (ignore), got {v!r}")  # fmt: skip
                    raise ValueError(msg)
        else:
            msg = f"messages: expected ManualControlOut or RcOverrideOut, got {type(m).__name__}"
            raise ValueError(msg)


def _rc(values: Mapping[int, int]) -> RcOverrideOut:
    """An override of the given channels (1-based -> us), every other channel ignored."""
    ch = [RC_IGNORE] * RC_CHANNELS
    for c, v in values.items():
        ch[c - 1] = int(v)
    return RcOverrideOut(tuple(ch))


def _read_only(*arrays: Vec) -> None:
    for a in arrays:
        a.setflags(write=False)


_MC_AXES: Final = [FORWARD, LATERAL, YAW]
"""Pilot inputs carried by MANUAL_CONTROL x, y, r."""
_RC_AXES: Final = list(RC_CHANNEL_AXES)
"""Pilot inputs carried by RC channels 1..6."""


_realize_inputs: Callable[..., int] = pilot_kernel.realize_inputs
_channel_offsets: Callable[..., None] = channel_offsets
_manual_control_fields: Callable[..., None] = manual_control_fields
_kernel_forward: Callable[..., None] = pilot_kernel.forward
_kernel_manual_control: Callable[..., None] = pilot_kernel.manual_control_command


class _Forward:
    """ArduSub's mixer, PWM and the T200 curve forwards (``bridge.pilot_kernel.forward``): what
    the vehicle does with the inputs it was sent, the per-wrench record."""

    def __init__(self, mixer: Mixer, curve: T200Curve, B: np.ndarray) -> None:
        f = mixer.factors
        # writable and C-ordered copies: the kernels' one signature (the values index alike)
        self.args = tuple(np.array(a, dtype=np.float64, order="C") for a in (
            f[:, [ROLL, PITCH, THROTTLE]], f[:, [YAW, FORWARD, LATERAL]], mixer.sense,
            curve.pwm, curve.force, B))  # fmt: skip
        """The mixer and curve arguments of ``pilot_kernel.forward`` (after the inputs)."""
        self.n = int(f.shape[0])

    def __call__(self, u: list[float]) -> tuple[Vec, Vec, Vec6]:
        """PWM (whole us), force along each e_i (N) and wrench of pilot inputs ``u``."""
        pwm, force, tau = np.empty(self.n), np.empty(self.n), np.empty(6)
        _kernel_forward(np.array(u, dtype=np.float64), *self.args, pwm, force, tau)
        return pwm, force, tau


class _Mapper:
    """What both output mappers share: the geometry, the allocator and the neutral command
    (subclasses set ``_B``, ``_alloc`` and ``_neutral`` in their constructor)."""

    _B: np.ndarray  # (6, n) configuration matrix
    _alloc: Allocator
    _neutral: ActuatorCommand

    @property
    def n_thrusters(self) -> int:
        return int(self._B.shape[1])

    @property
    def allocator(self) -> Allocator:
        return self._alloc

    def neutral(self) -> ActuatorCommand:
        return self._neutral


class PilotMapper(_Mapper):
    """``pilot`` mode: ArduSub's MANUAL mode is the mixer (VECTORED_6DOF, 8 thrusters).

    tau -> ``allocate`` (limits as reached through ArduSub, ``Mixer.force_limits``) ->
    ``PilotInverse.realizable_forces`` (same wrench, forces the 6-input mixer can make) -> the
    pilot inputs: ``PilotInverse.exact_inputs`` (the exact inverse, when the thrusts are
    reachable) or else ``PilotInverse.nearest_inputs`` (a bounded least squares through the
    mixer and T200 curve) -> the messages of the transport. The command's force, pwm and
    tau_achieved are recomputed from the values actually sent (integer message fields, joystick
    gain, ArduSub's truncations) through ArduSub's mixer and the T200 curve: the record is what
    the vehicle will do. Everything that does not depend on tau is computed at construction (the
    ``PilotInverse`` and its kernel tables); the per-wrench arithmetic of the inverse and of the
    record is compiled (``bridge.pilot_kernel``): some 30 us a wrench on a quiet core when the
    thrusts are reachable; a saturated wrench adds ``allocate``'s prioritised solve (at most
    64 active-set iterations per level) and ``nearest_inputs`` (at most 7 projections).
    """

    def __init__(self, vehicle: VehicleParams, output: OutputSettings,
                 setup: VehicleSetup | None = None) -> None:  # fmt: skip
        self._B = vehicle.B_config
        self._curve: T200Curve = t200_curve(output.voltage)
        if setup is not None and any(d < 0 for d in setup.directions):
            # MOT_n_DIRECTION multiplies motor n's mixed output before the clamp: the same as
            # mixing with row n of the factors negated (each group's largest magnitude is kept)
            factors = np.array(setup.directions)[:, None] * VECTORED_6DOF_FACTORS
            self._mixer = Mixer(factors=factors, sense=ardusub_sense(factors, self._B))
        else:
            self._mixer = Mixer.vectored_6dof(self._B)
        f_min, f_max = self._mixer.force_limits(self._curve)
        self._alloc = Allocator.from_vehicle(vehicle, f_min=f_min, f_max=f_max)
        self._f_lo = self._alloc.f_min + self._alloc._sat_tol  # allocate's saturation test
        self._f_hi = self._alloc.f_max - self._alloc._sat_tol
        self._inverse = PilotInverse(self._curve, self._B, mixer=self._mixer)
        pilot_kernel.warm()  # compiled or loaded now, not on the first wrench
        self._forward = _Forward(self._mixer, self._curve, self._B)
        self._kernel = self._inverse.kernel_arguments()
        self._transport = output.pilot.transport
        self.setup = setup
        self._gain = setup.gain if setup is not None else output.pilot.joystick_gain
        self._thr_gain = setup.throttle_gain if setup is not None else 1.0
        self._yaw_scale = setup.yaw_scale if setup is not None else 1.0
        self._st = setup is not None and setup.manual_control_st
        self._encode: Callable[[list[float]], tuple[tuple[ActuatorMessage, ...], list[float]]] = {
            PilotTransport.MANUAL_CONTROL: self._manual_control,
            PilotTransport.RC_OVERRIDE: self._rc_override,
        }[self._transport]
        n = self._B.shape[1]
        self._neutral = self._build(np.zeros(6), np.zeros(6), (False,) * n, neutral=True)

    @property
    def gain(self) -> float:
        """The joystick gain MANUAL_CONTROL is scaled for."""
        return self._gain

    def with_gain(self, gain: float) -> PilotMapper:
        """The same mapper for a vehicle whose joystick gain is now ``gain`` (PilotGain)."""
        other = copy.copy(self)
        other._gain = min(max(float(gain), 0.1), 1.0)
        other._encode = {
            PilotTransport.MANUAL_CONTROL: other._manual_control,
            PilotTransport.RC_OVERRIDE: other._rc_override,
        }[self._transport]
        n = self._B.shape[1]
        other._neutral = other._build(np.zeros(6), np.zeros(6), (False,) * n, neutral=True)
        return other

    @property
    def inverse(self) -> PilotInverse:
        """The precomputed mixer inverse (frame, curve and geometry of this mapper)."""
        return self._inverse

    def command(self, tau: Vec6) -> ActuatorCommand:
        t = as_vector(tau, 6, "tau")
        a = self._alloc
        f = a.B_pinv @ t  # allocate's fast path, without its result's arrays
        if ((f >= a.f_min) & (f <= a.f_max)).all():
            saturated = tuple(((f >= self._f_hi) | (f <= self._f_lo)).tolist())
        else:
            res = allocate(t, a)
            f, saturated = res.forces, tuple(res.saturated.tolist())
        return self._build(self._inputs(f), t, saturated)

    def _inputs(self, f: Vec) -> Vec6:
        """The pilot inputs for allocated forces ``f``: ``realizable_forces``, then the exact
        inverse (compiled, ``bridge.pilot_kernel``, where it applies), else the bounded least
        squares of ``PilotInverse.nearest_inputs``."""
        k = self._kernel
        if k is not None:
            fr, u_k = np.empty(self._B.shape[1]), np.empty(6)
            status = _realize_inputs(np.array(f), *k, fr, u_k)
            if status == pilot_kernel.EXACT:
                return u_k
            if status == pilot_kernel.NOT_EXACT:
                return self._inverse.nearest_inputs(fr)
        fr = self._inverse.realizable_forces(f)
        u = self._inverse.exact_inputs(fr)
        return u if u is not None else self._inverse.nearest_inputs(fr)

    def reachable_inputs(self, f: Vec) -> Vec6 | None:
        """The pilot inputs giving forces ``f`` (8,) exactly, when the mixer can, else None
        (``PilotInverse.exact_inputs``)."""
        return self._inverse.exact_inputs(f)

    # Both transports aim at the RC channels ``rc_override_from_inputs`` gives, 1500 + rint(400 u)
    # within 1100..1900 (``channel_offsets``); MANUAL_CONTROL reaches them through ArduSub's
    # joystick arithmetic (``manual_control_fields``); "sent" is what ArduSub then feeds its
    # mixer: (channel - 1500) / 400, yaw times ACRO_YAW_P / 4.5.
    def _offsets(self, u: list[float]) -> Vec6:
        """Channel - 1500 (us) per input; yaw divided by MANUAL's ACRO_YAW_P / 4.5."""
        d = np.empty(6)
        _channel_offsets(np.array(u), self._yaw_scale, d)
        return d

    def _sent(self, ch: list[float]) -> list[float]:
        """The inputs MANUAL mode makes of channels ``ch`` (input order, us)."""
        sent = [(c - PWM_NEUTRAL) / PWM_RANGE for c in ch]
        sent[YAW] *= self._yaw_scale
        return sent

    def _manual_control(self, u: list[float]) -> tuple[tuple[ActuatorMessage, ...], list[float]]:
        d = self._offsets(u)
        out = np.empty(10)
        _manual_control_fields(d, self._gain, self._thr_gain, out)
        return self._manual_control_messages(d, out), self._sent(out.tolist()[4:])

    def _manual_control_record(self, u: Vec6) -> tuple[tuple[ActuatorMessage, ...], Vec, Vec,
                                                       Vec6]:  # fmt: skip
        """``_manual_control`` then ``_forward`` in one compiled call
        (``pilot_kernel.manual_control_command``): the messages, pwm, force and wrench."""
        d, out = np.empty(6), np.empty(10)
        n = self._forward.n
        pwm, force, tau = np.empty(n), np.empty(n), np.empty(6)
        _kernel_manual_control(np.array(u, dtype=np.float64), float(self._yaw_scale),
                               float(self._gain), float(self._thr_gain), *self._forward.args, d,
                               out, pwm, force, tau)  # fmt: skip
        return self._manual_control_messages(d, out), pwm, force, tau

    def _manual_control_messages(self, d: Vec6, out: Vec) -> tuple[ActuatorMessage, ...]:
        """The messages of channel offsets ``d`` and ``manual_control_fields``' ``out``."""
        x, y, z, r, *ch = out.tolist()
        msgs: tuple[ActuatorMessage, ...]
        if self._st:
            # s and t are added to 1500 in us, without the gain
            msgs = (ManualControlOut(x=int(x), y=int(y), z=int(z), r=int(r), s=int(d[PITCH]),
                                     t=int(d[ROLL]), extensions=MC_EXTENSIONS_ST),)  # fmt: skip
        else:
            # MANUAL_CONTROL first: ArduSub writes its pitch/roll trims to channels 1, 2, which
            # the override right after it then replaces.
            msgs = (ManualControlOut(x=int(x), y=int(y), z=int(z), r=int(r)),
                    _rc({1: int(ch[PITCH]), 2: int(ch[ROLL])}))  # fmt: skip
        return msgs

    def _rc_override(self, u: list[float]) -> tuple[tuple[ActuatorMessage, ...], list[float]]:
        ch = (self._offsets(u) + PWM_NEUTRAL).tolist()
        channels = {c: int(ch[a]) for c, a in enumerate(_RC_AXES, start=1)}
        return (_rc(channels),), self._sent(ch)

    def _build(self, u: Vec6, tau: Vec6, saturated: tuple[bool, ...], *,
               neutral: bool = False) -> ActuatorCommand:  # fmt: skip
        if self._transport is PilotTransport.MANUAL_CONTROL:
            msgs, pwm, force, tau_achieved = self._manual_control_record(u)
        else:
            msgs, sent = self._encode([min(max(v, -1.0), 1.0) for v in u.tolist()])
            pwm, force, tau_achieved = self._forward(sent)
        check_actuator_messages(msgs)
        tau_req = np.array(tau, dtype=np.float64)
        _read_only(pwm, force, tau_achieved, tau_req)
        return ActuatorCommand(messages=msgs, force=force, pwm=pwm, tau_requested=tau_req,
                               tau_achieved=tau_achieved, saturated=saturated,
                               neutral=neutral)  # fmt: skip


class ThrusterMapper(_Mapper):
    """``thrusters`` mode: one PWM per thruster on its RC override channel (passthrough outputs).

    tau -> ``allocate`` (limits: the T200's range at the configured PWM range, through each
    thruster's sense) -> T200 thrust sense_i f_i -> PWM (inverse curve, whole us, clipped to
    [pwm_min, pwm_max]) -> force recomputed from the PWM sent.
    """

    def __init__(self, vehicle: VehicleParams, output: OutputSettings) -> None:
        ts = output.thrusters
        self._B = vehicle.B_config
        self._curve = t200_curve(output.voltage)
        sense = (np.array(ts.sense, dtype=np.float64) if ts.sense is not None
                 else Mixer.vectored_6dof(self._B).sense.copy())  # fmt: skip
        self._sense = sense
        self._channels = ts.channels
        self._pwm_min, self._pwm_max = ts.pwm_min, ts.pwm_max
        t_lo = float(self._curve.pwm_to_force(float(ts.pwm_min)))
        t_hi = float(self._curve.pwm_to_force(float(ts.pwm_max)))
        f_min = np.where(sense > 0, t_lo, -t_hi)
        f_max = np.where(sense > 0, t_hi, -t_lo)
        self._alloc = Allocator.from_vehicle(vehicle, f_min=f_min, f_max=f_max)
        n = self._B.shape[1]
        self._neutral = self._build(np.full(n, PWM_NEUTRAL), np.zeros(6), (False,) * n,
                                    neutral=True)  # fmt: skip

    def command(self, tau: Vec6) -> ActuatorCommand:
        t = as_vector(tau, 6, "tau")
        res = allocate(t, self._alloc)
        pwm = self._curve.force_to_pwm(self._sense * res.forces)
        pwm = np.clip(np.rint(pwm), self._pwm_min, self._pwm_max)
        return self._build(pwm, t, tuple(bool(s) for s in res.saturated))

    def _build(self, pwm: Vec, tau: Vec6, saturated: tuple[bool, ...], *,
               neutral: bool = False) -> ActuatorCommand:  # fmt: skip
        msgs = (_rc({c: int(p) for c, p in zip(self._channels, pwm.tolist(), strict=True)}),)
        check_actuator_messages(msgs, pwm_min=self._pwm_min, pwm_max=self._pwm_max)
        pwm = np.array(pwm, dtype=np.float64)
        force = self._sense * self._curve.pwm_to_force(pwm)
        tau_achieved = self._B @ force
        tau_req = np.array(tau, dtype=np.float64)
        _read_only(pwm, force, tau_achieved, tau_req)
        return ActuatorCommand(messages=msgs, force=force, pwm=pwm, tau_requested=tau_req,
                               tau_achieved=tau_achieved, saturated=saturated,
                               neutral=neutral)  # fmt: skip


MAPPERS: Final[Mapping[OutputMode, Callable[[VehicleParams, OutputSettings], Mapper]]] = {
    OutputMode.PILOT: PilotMapper,
    OutputMode.THRUSTERS: ThrusterMapper,
}


def make_mapper(vehicle: VehicleParams, output: OutputSettings,
                setup: VehicleSetup | None = None) -> Mapper:  # fmt: skip
    """The mapper of ``output.mode`` for ``vehicle``, as the vehicle read back (``setup``) is
    set up; without ``setup``: every direction +1, gain from the config, 4.1 transport."""
    if output.mode is OutputMode.PILOT:
        return PilotMapper(vehicle, output, setup)
    return ThrusterMapper(vehicle, output)
