"""mavlink-bridge: the real vehicle's stand-in on the Zenoh contract, over MAVLink to ArduSub.

A drop-in replacement for plant-service: it publishes ``{ns}/state`` (VehicleState) from the
autopilot's telemetry, realises each ``{ns}/wrench`` as thruster commands on the autopilot, and
declares ``{ns}/alive/bridge``; the controller cannot tell which of the two it talks to. Every
command it sends is also published on ``{ns}/thrusters`` (ThrusterCommand), and its link and
output state on ``{ns}/bridge/status`` (BridgeStatus).

The file is layered like the package (pure parts first, transport last):

1. Actuator mapping (pure): wrench -> allocation -> ``pilot`` (inverse of ArduSub's mixer and the
   T200 curve -> MANUAL_CONTROL + RC override of channels 1, 2) or ``thrusters`` (PWM per RC
   channel). Every outgoing value is checked against its limits before it can be sent.
2. Telemetry (pure): ATTITUDE_QUATERNION + LOCAL_POSITION_NED (or ODOMETRY) -> VehicleState,
   velocity rotated into the body frame, the autopilot's time_boot_ms carried through as stamp.
3. ``BridgeCore`` (no I/O, time passed in): the link and output state machine. Output is
   neutral when the controller's liveliness token is gone or no wrench came for
   ``wrench_timeout``; nothing is sent while no vehicle heartbeat came for ``heartbeat_timeout``.
4. ``MavlinkLink``: the only code that touches pymavlink connections.
5. ``BridgeService``: Zenoh in and out, the threads, the start-up and shut-down sequences.

Threads: the wrench thread (the newest wrench from a RingChannel(1): map, then send at once),
Zenoh's callback for the controller's token (neutral at once), the MAVLink receive thread
(heartbeats, telemetry -> state, COMMAND_ACKs), the output thread
(re-sends the last command at ``rate_hz``, detects timeouts and the lost link) and the
housekeeping thread (our GCS heartbeat, status). One lock guards the core; sends happen under it
so commands leave in the order they were decided.

Time: everything runs on the injected monotonic Clock (never wall-clock time for decisions).

One controller per namespace: only the wrenches of the source it follows are realised, by the
rules of :mod:`interfaces.sources` (a source is live while its ``{ns}/alive/controller/<zid>``
token is there); another source's are refused, counted under ``foreign_wrench_source`` and
logged, and the summary names them (``wrench_sources``). Its own states carry its source id and
it declares ``{ns}/alive/bridge/<zid>`` next to ``{ns}/alive/bridge``.
"""

from __future__ import annotations

import copy
import json
import logging
import math
import os
import select
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, Final, Protocol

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
    PilotInverse,
    ardusub_sense,
)
from bridge.config import (
    BridgeConfig,
    MavlinkSettings,
    OutputMode,
    OutputSettings,
    PilotTransport,
    PositionSource,
    TelemetrySettings,
)
from bridge.vehicle_setup import (
    OPTIONAL_PARAMETERS,
    Preflight,
    VehicleSetup,
    assess,
    generation_of,
    parameters_to_read,
    version_text,
)
from interfaces.allocation import Allocator, allocate
from interfaces.arrays import Vec, Vec6, as_vector
from interfaces.clock import Clock, MonotonicClock
from interfaces.errors import EncodingError, RejectCounter
from interfaces.keys import Keys, Role
from interfaces.messages import BridgeStatus, ThrusterCommand, VehicleState, Wrench
from interfaces.quaternion import QUAT_NORM_TOLERANCE, rotation_matrix
from interfaces.sources import SourceFollower, sample_source, source_info
from interfaces.t200 import PWM_NEUTRAL, T200Curve, t200_curve
from interfaces.vehicle import VehicleParams

__all__ = [
    "MAPPERS",
    "RC_IGNORE",
    "ActuatorCommand",
    "ActuatorMessage",
    "Attitude",
    "BridgeCore",
    "BridgeService",
    "Link",
    "LinkError",
    "LinkState",
    "LocalPosition",
    "ManualControlOut",
    "Mapper",
    "MavlinkLink",
    "OdometryFix",
    "OutputState",
    "PilotMapper",
    "RcOverrideOut",
    "Reason",
    "Step",
    "TelemetryError",
    "TelemetryFusion",
    "ThrusterMapper",
    "VehicleHeartbeat",
    "attitude_of",
    "check_actuator_messages",
    "heartbeat_of",
    "local_position_of",
    "make_mapper",
    "mavutil_v2",
    "odometry_of",
    "status_key",
]

log = logging.getLogger("mavlink-bridge")

# --- MAVLink numbers (common.xml), so that only MavlinkLink imports pymavlink ------------------

MAV_TYPE_GCS: Final = 6
MAV_AUTOPILOT_INVALID: Final = 8
MAV_STATE_ACTIVE: Final = 4
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: Final = 1
MAV_MODE_FLAG_SAFETY_ARMED: Final = 128
MAV_CMD_DO_SET_MODE: Final = 176
MAV_CMD_COMPONENT_ARM_DISARM: Final = 400
MAV_CMD_SET_MESSAGE_INTERVAL: Final = 511
MAV_CMD_REQUEST_MESSAGE: Final = 512
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: Final = 520
MSG_ID_AUTOPILOT_VERSION: Final = 148
MAV_RESULT_ACCEPTED: Final = 0
MAV_RESULT_IN_PROGRESS: Final = 5
MAV_RESULT_NAMES: Final = {
    0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
    5: "IN_PROGRESS", 6: "CANCELLED",
}  # fmt: skip
MSG_ID_ATTITUDE_QUATERNION: Final = 31
MSG_ID_LOCAL_POSITION_NED: Final = 32
MSG_ID_ODOMETRY: Final = 331
MAV_FRAME_LOCAL_NED: Final = 1
MAV_FRAME_BODY_FRD: Final = 12

RC_IGNORE: Final = 65535
"""RC_CHANNELS_OVERRIDE value that leaves a channel alone (UINT16_MAX, every channel)."""
RC_CHANNELS: Final = 18
MANUAL_CONTROL_LIMITS: Final = {"x": (-1000, 1000), "y": (-1000, 1000), "z": (0, 1000),
                                "r": (-1000, 1000), "s": (-1000, 1000), "t": (-1000, 1000),
                                "extensions": (0, 3)}  # fmt: skip
"""MANUAL_CONTROL fields as ArduSub reads them (z: 500 is neutral throttle; s, t pitch and roll
in us from 4.6 on, flagged by enabled_extensions bits 0 and 1)."""
MC_EXTENSIONS_ST: Final = 3


def status_key(keys: Keys) -> str:
    """``{ns}/bridge/status``: where BridgeStatus goes (beside ``{ns}/thrusters``)."""
    return keys.bridge_status


# === 1. actuator mapping (pure) ================================================================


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


def _joystick_channel(v: float, scale: float, base: float) -> float:
    """ArduSub's channel (us) for a joystick value v: int(v scale + base) within 1100..1900."""
    return min(max(float(math.trunc(v * scale + base)), 1100.0), 1900.0)


def _reach(target: float, scale: float, base: float, lo: float, hi: float) -> float:
    """The smallest integer v in [lo, hi] with int(v scale + base) >= target (us)."""
    v = min(max(float(math.ceil((target - base) / scale - 1e-9)), lo), hi)
    if _joystick_channel(v, scale, base) < target and v < hi:  # float rounding at a step
        v += 1.0
    return v


_realize_inputs: Callable[..., int] = pilot_kernel.realize_inputs
_kernel_forward: Callable[..., None] = pilot_kernel.forward


class _Forward:
    """ArduSub's mixer, PWM and the T200 curve forwards (``bridge.pilot_kernel.forward``): what
    the vehicle does with the inputs it was sent, the per-wrench record."""

    def __init__(self, mixer: Mixer, curve: T200Curve, B: np.ndarray) -> None:
        f = mixer.factors
        self._args = tuple(np.ascontiguousarray(a, dtype=np.float64) for a in (
            f[:, [ROLL, PITCH, THROTTLE]], f[:, [YAW, FORWARD, LATERAL]], mixer.sense,
            curve.pwm, curve.force, B))  # fmt: skip
        self._n = int(f.shape[0])

    def __call__(self, u: list[float]) -> tuple[Vec, Vec, Vec6]:
        """PWM (whole us), force along each e_i (N) and wrench of pilot inputs ``u``."""
        pwm, force, tau = np.empty(self._n), np.empty(self._n), np.empty(6)
        _kernel_forward(np.array(u, dtype=np.float64), *self._args, pwm, force, tau)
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
        other._encode = {PilotTransport.MANUAL_CONTROL: other._manual_control,
                         PilotTransport.RC_OVERRIDE: other._rc_override}[self._transport]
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
    # within 1100..1900 (round(1500 + a) = 1500 + rint(a): both round half to even), in plain
    # floats (the scalar helpers cost ~0.15 ms per command, on the wrench-to-MAVLink latency path).
    # MANUAL_CONTROL reaches a channel through ArduSub's joystick arithmetic (joystick.cpp):
    # channel = int(1500 + 0.4 g v) for v = x, y, r and int(0.8 g z + int(1500 - 400 g)) for the
    # throttle, truncated to whole us; the smallest v that truncates onto the target is sent, and
    # "sent" is what ArduSub then feeds its mixer: (channel - 1500) / 400.
    def _offsets(self, u: list[float]) -> list[float]:
        """Channel - 1500 (us) per input; yaw divided by MANUAL's ACRO_YAW_P / 4.5."""
        k = self._yaw_scale
        return [min(max(float(round(PWM_RANGE * (v / k if a == YAW else v))), -PWM_RANGE),
                    PWM_RANGE) for a, v in enumerate(u)]  # fmt: skip

    def _sent(self, ch: list[float]) -> list[float]:
        """The inputs MANUAL mode makes of channels ``ch`` (input order, us)."""
        sent = [(c - PWM_NEUTRAL) / PWM_RANGE for c in ch]
        sent[YAW] *= self._yaw_scale
        return sent

    def _manual_control(self, u: list[float]) -> tuple[tuple[ActuatorMessage, ...], list[float]]:
        g = self._gain
        d = self._offsets(u)
        s = 0.4 * g
        x, y, r = (_reach(d[a] + PWM_NEUTRAL, s, PWM_NEUTRAL, -1000.0, 1000.0) for a in _MC_AXES)
        ts = 0.8 * g * self._thr_gain  # throttleScale
        base = float(int(PWM_NEUTRAL - 500.0 * ts))  # throttleBase, an int16 in ArduSub
        z = _reach(d[THROTTLE] + PWM_NEUTRAL, ts, base, 0.0, 1000.0)
        ch = [0.0] * 6
        ch[FORWARD] = _joystick_channel(x, s, PWM_NEUTRAL)
        ch[LATERAL] = _joystick_channel(y, s, PWM_NEUTRAL)
        ch[YAW] = _joystick_channel(r, s, PWM_NEUTRAL)
        ch[THROTTLE] = _joystick_channel(z, ts, base)
        ch[PITCH] = d[PITCH] + PWM_NEUTRAL
        ch[ROLL] = d[ROLL] + PWM_NEUTRAL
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
        return msgs, self._sent(ch)

    def _rc_override(self, u: list[float]) -> tuple[tuple[ActuatorMessage, ...], list[float]]:
        d = self._offsets(u)
        ch = [PWM_NEUTRAL + v for v in d]
        channels = {c: int(ch[a]) for c, a in enumerate(_RC_AXES, start=1)}
        return (_rc(channels),), self._sent(ch)

    def _build(self, u: Vec6, tau: Vec6, saturated: tuple[bool, ...], *,
               neutral: bool = False) -> ActuatorCommand:  # fmt: skip
        msgs, sent = self._encode([min(max(v, -1.0), 1.0) for v in u.tolist()])
        check_actuator_messages(msgs)
        pwm, force, tau_achieved = self._forward(sent)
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


# === 2. telemetry -> state (pure) ==============================================================


class TelemetryError(ValueError):
    """A telemetry message that cannot be used; ``reason`` is the counted, stable spelling."""

    def __init__(self, message: str, *, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True, slots=True)
class Attitude:
    """ATTITUDE_QUATERNION: time_boot_ms (ms), q body(FRD)->NED scalar first, body rates rad/s."""

    time_boot_ms: int
    q: tuple[float, float, float, float]
    omega: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class LocalPosition:
    """LOCAL_POSITION_NED: time_boot_ms (ms), NED position (m) and NED velocity (m/s)."""

    time_boot_ms: int
    p_n: tuple[float, float, float]
    v_n: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class OdometryFix:
    """ODOMETRY: time_usec (us), NED position (m), velocity (m/s) in the body (FRD) or NED frame."""

    time_usec: int
    p_n: tuple[float, float, float]
    v: tuple[float, float, float]
    v_in_body: bool


def attitude_of(m: Any) -> Attitude:
    """Attitude from a pymavlink ATTITUDE_QUATERNION (q1..q4 = w, x, y, z)."""
    return Attitude(int(m.time_boot_ms), (float(m.q1), float(m.q2), float(m.q3), float(m.q4)),
                    (float(m.rollspeed), float(m.pitchspeed), float(m.yawspeed)))  # fmt: skip


def local_position_of(m: Any) -> LocalPosition:
    """LocalPosition from a pymavlink LOCAL_POSITION_NED."""
    return LocalPosition(int(m.time_boot_ms), (float(m.x), float(m.y), float(m.z)),
                         (float(m.vx), float(m.vy), float(m.vz)))  # fmt: skip


def odometry_of(m: Any) -> OdometryFix:
    """OdometryFix from a pymavlink ODOMETRY; TelemetryError for frames other than NED/FRD."""
    if int(m.frame_id) != MAV_FRAME_LOCAL_NED:
        msg = (f"ODOMETRY frame_id: expected MAV_FRAME_LOCAL_NED ({MAV_FRAME_LOCAL_NED}), got "
               f"{m.frame_id}")  # fmt: skip
        raise TelemetryError(msg, reason="odometry_frame")
    child = int(m.child_frame_id)
    if child not in (MAV_FRAME_BODY_FRD, MAV_FRAME_LOCAL_NED):
        msg = (f"ODOMETRY child_frame_id: expected MAV_FRAME_BODY_FRD ({MAV_FRAME_BODY_FRD}) or "
               f"MAV_FRAME_LOCAL_NED ({MAV_FRAME_LOCAL_NED}), got {child}")  # fmt: skip
        raise TelemetryError(msg, reason="odometry_frame")
    return OdometryFix(int(m.time_usec), (float(m.x), float(m.y), float(m.z)),
                       (float(m.vx), float(m.vy), float(m.vz)),
                       child == MAV_FRAME_BODY_FRD)  # fmt: skip


_REBOOT_JUMP_MS: Final = 1000
"""time_boot_ms going back by more than this is a reboot of the autopilot, not reordering."""


class TelemetryFusion:
    """Latest attitude + position -> VehicleState, one per new attitude, at most state_rate_hz.

    The state's stamp is the attitude's time_boot_ms in ns (the autopilot's clock, carried
    through). If it jumps back by more than 1 s (the autopilot rebooted) an offset keeps stamps
    increasing; a smaller step back is a reordered datagram and is dropped. Position and
    velocity: ``position_source`` (ODOMETRY when present for ``auto``), not older than
    ``odometry_timeout`` (by arrival), the velocity rotated into the body frame with the newest
    attitude: v_b = R(q)^T v_n (Fossen 2021, Eq. 2.18).
    """

    def __init__(self, settings: TelemetrySettings) -> None:
        self._source = settings.position_source
        self._stale_ns = int(settings.odometry_timeout * 1e9)
        self._min_gap_ms = 0.75 * 1000.0 / settings.state_rate_hz  # tolerate arrival jitter
        self._att: Attitude | None = None
        self._lp: tuple[LocalPosition, int] | None = None
        self._od: tuple[OdometryFix, int] | None = None
        self._last_boot_ms: int | None = None
        self._last_pub_ms: int | None = None
        self._offset_ms = 0
        self.reboots = 0

    def on_local_position(self, lp: LocalPosition, now_ns: int) -> None:
        _finite_or_raise((*lp.p_n, *lp.v_n), "LOCAL_POSITION_NED")
        self._lp = (lp, now_ns)

    def on_odometry(self, od: OdometryFix, now_ns: int) -> None:
        _finite_or_raise((*od.p_n, *od.v), "ODOMETRY")
        self._od = (od, now_ns)

    def on_attitude(self, att: Attitude, now_ns: int) -> VehicleState | None:
        """The state to publish for this attitude, or None (rate limit, no position yet).

        Raises:
            TelemetryError: non-finite values, a quaternion far from unit norm, or a
                reordered (older) attitude.
        """
        _finite_or_raise((*att.q, *att.omega), "ATTITUDE_QUATERNION")
        norm = math.sqrt(sum(c * c for c in att.q))
        if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
            msg = (f"ATTITUDE_QUATERNION q: expected a unit quaternion (norm within "
                   f"{QUAT_NORM_TOLERANCE} of 1), got norm {norm:.6g}")  # fmt: skip
            raise TelemetryError(msg, reason="bad_quaternion")
        t = att.time_boot_ms
        if self._last_boot_ms is not None and t < self._last_boot_ms:
            if self._last_boot_ms - t <= _REBOOT_JUMP_MS:
                msg = f"ATTITUDE_QUATERNION time_boot_ms {t} is before {self._last_boot_ms}"
                raise TelemetryError(msg, reason="telemetry_out_of_order")
            last_stamp = self._last_boot_ms + self._offset_ms
            self._offset_ms = last_stamp + 1 - t
            self.reboots += 1
            log.warning("autopilot time_boot_ms went back from %d to %d ms (reboot?): stamps "
                        "continue from %d ms", self._last_boot_ms, t, last_stamp)  # fmt: skip
        self._last_boot_ms = t
        self._att = att
        stamp_ms = t + self._offset_ms
        if self._last_pub_ms is not None and stamp_ms - self._last_pub_ms < self._min_gap_ms:
            return None
        pos = self._position(now_ns)
        if pos is None:
            return None
        p_n, v, in_body = pos
        q = np.array(att.q) / norm
        v_b = np.array(v) if in_body else rotation_matrix(q).T @ np.array(v)
        self._last_pub_ms = stamp_ms
        return VehicleState(stamp_ns=stamp_ms * 1_000_000, eta=np.array([*p_n, *q.tolist()]),
                            nu=np.array([*v_b.tolist(), *att.omega]))  # fmt: skip

    def _position(
        self, now_ns: int
    ) -> tuple[tuple[float, float, float], tuple[float, float, float], bool] | None:
        fresh_od = self._od is not None and now_ns - self._od[1] <= self._stale_ns
        fresh_lp = self._lp is not None and now_ns - self._lp[1] <= self._stale_ns
        use_od = {PositionSource.ODOMETRY: True, PositionSource.LOCAL_POSITION_NED: False,
                  PositionSource.AUTO: fresh_od}[self._source]  # fmt: skip
        if use_od:
            if not fresh_od or self._od is None:
                return None
            od = self._od[0]
            return od.p_n, od.v, od.v_in_body
        if not fresh_lp or self._lp is None:
            return None
        lp = self._lp[0]
        return lp.p_n, lp.v_n, False


def _finite_or_raise(values: Sequence[float], what: str) -> None:
    if not all(math.isfinite(v) for v in values):
        msg = f"{what}: expected finite numbers, got {list(values)}"
        raise TelemetryError(msg, reason="non_finite_telemetry")


# === 3. the link and output state machine (no I/O) =============================================


class LinkState(StrEnum):
    WAITING = "waiting"
    UP = "up"
    LOST = "lost"


class OutputState(StrEnum):
    ACTIVE = "active"
    NEUTRAL = "neutral"
    STOPPED = "stopped"


class Reason(StrEnum):
    """Why the output is neutral or stopped (BridgeStatus.reason)."""

    NONE = ""
    STARTING = "starting"
    NO_CONTROLLER = "no_controller"
    CONTROLLER_GONE = "controller_gone"
    NO_WRENCH = "no_wrench"
    WRENCH_TIMEOUT = "wrench_timeout"
    WRONG_MODE = "wrong_mode"
    NO_POSITION = "no_position"
    """The vehicle sends no position (LOCAL_POSITION_NED or ODOMETRY): no state to publish."""
    NO_LINK = "no_link"
    LINK_LOST = "link_lost"
    SHUTDOWN = "shutdown"


@dataclass(frozen=True, slots=True)
class VehicleHeartbeat:
    """The fields of the vehicle's HEARTBEAT the bridge uses."""

    system: int
    component: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)


def heartbeat_of(m: Any) -> VehicleHeartbeat:
    """VehicleHeartbeat from a pymavlink HEARTBEAT."""
    return VehicleHeartbeat(system=int(m.get_srcSystem()), component=int(m.get_srcComponent()),
                            mav_type=int(m.type), autopilot=int(m.autopilot),
                            base_mode=int(m.base_mode), custom_mode=int(m.custom_mode),
                            system_status=int(m.system_status))  # fmt: skip


@dataclass(frozen=True, slots=True)
class Step:
    """What to do after one core event: messages to send now, a record to publish, status."""

    send: tuple[ActuatorMessage, ...] = ()
    publish: ThrusterCommand | None = None
    status_changed: bool = False


_NOTHING: Final = Step()


class BridgeCore:
    """The bridge's decisions, as a function of events and the time they happen (ns).

    Output, highest rule first: shutting down -> stopped; no vehicle heartbeat yet or none for
    ``heartbeat_timeout`` -> stopped (nothing is sent); the vehicle not read back yet
    (``await_setup``) -> stopped; set-up not done -> neutral; the vehicle
    left the flight mode the bridge set (``require_mode``) -> neutral; no position fix for 1 s
    (``require_position``: no state to publish, so none to answer) -> neutral; controller's token
    absent -> neutral (and the cached wrench is dropped); no wrench yet, or none for
    ``wrench_timeout`` -> neutral; else active. Entering neutral sends neutral at once; the
    current command is re-sent whenever ``1 / rate_hz`` passed without a send (1.5 / rate_hz
    after a wrench's own send: wrenches at the stream's rate make the stream, a late one is
    covered by a re-send, and the two do not both go out each period). A dry run decides the
    same but sends nothing. Not thread-safe: the service holds a lock around every call.
    """

    def __init__(self, *, mapper: Mapper, output: OutputSettings, heartbeat_timeout: float,
                 flight_mode: int, dry_run: bool, require_mode: bool = False,
                 require_position: bool = False, await_setup: bool = False) -> None:  # fmt: skip
        self._neutral = mapper.neutral()
        self.require_position = require_position
        self._set_up = not await_setup
        self._period_ns = round(1e9 / output.rate_hz)
        self._timeout_ns = round(output.wrench_timeout * 1e9)
        self._hb_timeout_ns = round(heartbeat_timeout * 1e9)
        self.flight_mode = flight_mode
        self.require_mode = require_mode
        self.dry_run = dry_run
        self.rejects = RejectCounter()
        self.link = LinkState.WAITING
        self.vehicle: VehicleHeartbeat | None = None
        self.ready = False
        self.controller_alive = False
        self._controller_seen = False
        self._shutdown = False
        self._hb_ns: int | None = None
        self._cmd: ActuatorCommand | None = None
        self._cmd_stamp = -1
        self._rx_ns: int | None = None
        self._last_send_ns: int | None = None
        self._resend_ns = self._period_ns  # re-send after this long without a send
        self._state_stamp_ns = 0
        self._state_pub_ns: int | None = None
        self.output, self.reason = OutputState.STOPPED, Reason.NO_LINK
        self._pos_ns: int | None = None
        self._pos_timeout_ns = 1_000_000_000
        self.commands_sent = 0
        self.wrenches = 0
        self.states_published = 0
        self.link_losses = 0

    # --- events --------------------------------------------------------------------------
    def on_heartbeat(self, hb: VehicleHeartbeat, now: int) -> Step:
        """A heartbeat of the vehicle: the link is up (again); armed and mode tracked."""
        prev = self.vehicle
        self.vehicle = hb
        self._hb_ns = now
        changed = False
        if self.link is not LinkState.UP:
            log.info("vehicle heartbeat: system %d component %d, type %d, autopilot %d, "
                     "%s, mode %d%s", hb.system, hb.component, hb.mav_type, hb.autopilot,
                     "armed" if hb.armed else "disarmed", hb.custom_mode,
                     " (link restored)" if self.link is LinkState.LOST else "")  # fmt: skip
            self.link = LinkState.UP
            changed = True
        elif prev is not None:
            if prev.armed != hb.armed:
                (log.info if hb.armed else log.warning)("vehicle %s", "armed" if hb.armed
                                                        else "disarmed")  # fmt: skip
                changed = True
            if prev.custom_mode != hb.custom_mode:
                level = logging.INFO if hb.custom_mode == self.flight_mode else logging.WARNING
                log.log(level, "vehicle flight mode %d -> %d", prev.custom_mode, hb.custom_mode)
                changed = True
        return self._evaluate(now, changed)

    def on_wrench(self, stamp_ns: int, cmd: ActuatorCommand, now: int) -> Step:
        """A decoded, mapped wrench: realise it at once when the output is active.

        Dropped (counted): a wrench older than the last one (``stale_wrench``), and once states
        are published, one that answers an old state (``wrench_for_old_state``): its stamp is
        more than ``wrench_timeout`` behind the newest state's, or it is not newer than that
        state and no state went out for ``wrench_timeout`` (wrenches that waited in a buffer
        while this process was stopped or starved must not drive the vehicle).
        """
        if stamp_ns < self._cmd_stamp:
            self.rejects.add("stale_wrench")
            return _NOTHING
        if self._state_pub_ns is not None and (
                stamp_ns < self._state_stamp_ns - self._timeout_ns
                or (stamp_ns <= self._state_stamp_ns
                    and now - self._state_pub_ns > self._timeout_ns)):  # fmt: skip
            self.rejects.add("wrench_for_old_state")
            return _NOTHING
        self.wrenches += 1
        if not self.controller_alive:
            self.rejects.add("no_controller_token")  # not from a live controller: ignored
            return self._evaluate(now, False)
        self._cmd, self._cmd_stamp, self._rx_ns = cmd, stamp_ns, now
        out, reason = self._decide(now)
        changed = self._transition(out, reason, now)
        if out is OutputState.ACTIVE:
            record = cmd.thruster_command(stamp_ns, dry_run=self.dry_run)
            step = self._send(cmd, now, publish=record, changed=changed)
            # the next wrench is due one period on: re-send only if it is half a period late
            # (not twice per period, the re-send racing the wrench)
            self._resend_ns = self._period_ns + self._period_ns // 2
            return step
        return Step(status_changed=changed)

    def on_controller(self, alive: bool, now: int) -> Step:
        """The controller's liveliness token appeared (True) or disappeared (False)."""
        self.controller_alive = alive
        if alive:
            self._controller_seen = True
        else:
            self._cmd, self._rx_ns = None, None
        return self._evaluate(now, False)

    def on_position(self, now: int) -> Step:
        """A position fix (LOCAL_POSITION_NED or ODOMETRY) arrived."""
        had = self._has_position(now)
        self._pos_ns = now
        return self._evaluate(now, not had)

    def set_mapper(self, mapper: Mapper) -> None:
        """Map with ``mapper`` from now on (the vehicle read back, or its gain changed); with
        ``await_setup``, nothing is sent before the first call (or ``set_ready``)."""
        self._neutral = mapper.neutral()
        self._set_up = True

    def _has_position(self, now: int) -> bool:
        return self._pos_ns is not None and now - self._pos_ns <= self._pos_timeout_ns

    def set_ready(self, now: int) -> Step:
        """Set-up done (mode set, armed if asked): wrenches may now be realised."""
        self.ready = True
        self._set_up = True
        return self._evaluate(now, True)

    def shutdown(self, now: int) -> Step:
        """Stop: neutral once (unless nothing may be sent), then nothing more."""
        was = self.output
        self._shutdown = True
        self._transition(OutputState.STOPPED, Reason.SHUTDOWN, now)
        if was is OutputState.STOPPED:
            return Step(status_changed=True)
        return self._send(self._neutral, now, publish=self._neutral_record(), changed=True)

    def tick(self, now: int) -> Step:
        """Periodic: timeouts, the lost link, and re-sending at ``rate_hz``."""
        return self._evaluate(now, False)

    def note_state(self, stamp_ns: int, now: int) -> None:
        """A state was published at ``now`` (neutral records carry its stamp; wrenches answering
        much older ones are dropped, see ``on_wrench``)."""
        self._state_stamp_ns = stamp_ns
        self._state_pub_ns = now
        self.states_published += 1

    @property
    def publishing_states(self) -> bool:
        """States go out once set-up is done and while the link is up."""
        return self.ready and self.link is LinkState.UP and not self._shutdown

    def deadline(self, now: int) -> int:
        """When ``tick`` must run next, ns."""
        t = now + self._period_ns
        if self.output is not OutputState.STOPPED and self._last_send_ns is not None:
            t = min(t, self._last_send_ns + self._resend_ns)
        if self.output is OutputState.ACTIVE and self._rx_ns is not None:
            t = min(t, self._rx_ns + self._timeout_ns + 1)
        if self.link is LinkState.UP and self._hb_ns is not None:
            t = min(t, self._hb_ns + self._hb_timeout_ns + 1)
        if self._pos_ns is not None and self._has_position(now):
            t = min(t, self._pos_ns + self._pos_timeout_ns + 1)
        return max(t, now)

    def status(self, now: int) -> BridgeStatus:
        hb = self.vehicle
        reasons, counts = self.rejects.as_lists()
        return BridgeStatus(
            stamp_ns=now, link=self.link.value, output=self.output.value, reason=self.reason.value,
            vehicle_system=hb.system if hb else 0, armed=hb.armed if hb else False,
            custom_mode=hb.custom_mode if hb else 0,
            mode_ok=hb is not None and hb.custom_mode == self.flight_mode, dry_run=self.dry_run,
            heartbeat_age=(now - self._hb_ns) / 1e9 if self._hb_ns is not None else -1.0,
            wrench_age=(now - self._rx_ns) / 1e9 if self._rx_ns is not None else -1.0,
            commands_sent=self.commands_sent, states_published=self.states_published,
            rejected_total=self.rejects.total, reject_reasons=tuple(reasons),
            reject_counts=tuple(counts),
        )  # fmt: skip

    # --- internals -------------------------------------------------------------------------
    def _decide(self, now: int) -> tuple[OutputState, Reason]:
        if self._shutdown:
            return OutputState.STOPPED, Reason.SHUTDOWN
        if self.link is LinkState.WAITING:
            return OutputState.STOPPED, Reason.NO_LINK
        if self.link is LinkState.LOST:
            return OutputState.STOPPED, Reason.LINK_LOST
        if not self._set_up:
            return OutputState.STOPPED, Reason.STARTING  # even neutral depends on the set-up
        if not self.ready:
            return OutputState.NEUTRAL, Reason.STARTING
        if self.require_mode and self.vehicle is not None and (
                self.vehicle.custom_mode != self.flight_mode):  # fmt: skip
            return OutputState.NEUTRAL, Reason.WRONG_MODE  # the inputs would mean something else
        if self.require_position and not self._has_position(now):
            return OutputState.NEUTRAL, Reason.NO_POSITION  # no state: nothing to answer
        if not self.controller_alive:
            return OutputState.NEUTRAL, (Reason.CONTROLLER_GONE if self._controller_seen
                                         else Reason.NO_CONTROLLER)  # fmt: skip
        if self._cmd is None or self._rx_ns is None:
            return OutputState.NEUTRAL, Reason.NO_WRENCH
        if now - self._rx_ns > self._timeout_ns:
            return OutputState.NEUTRAL, Reason.WRENCH_TIMEOUT
        return OutputState.ACTIVE, Reason.NONE

    def _check_link(self, now: int) -> bool:
        if (self.link is LinkState.UP and self._hb_ns is not None
                and now - self._hb_ns > self._hb_timeout_ns):  # fmt: skip
            self.link = LinkState.LOST
            self.link_losses += 1
            log.error("MAVLink heartbeat lost: none for %.1f s; stopped sending to the vehicle",
                      (now - self._hb_ns) / 1e9)  # fmt: skip
            return True
        return False

    def _transition(self, out: OutputState, reason: Reason, now: int) -> bool:
        if (out, reason) == (self.output, self.reason):
            return False
        detail = ""
        if reason is Reason.WRENCH_TIMEOUT and self._rx_ns is not None:
            detail = f" (no wrench for {(now - self._rx_ns) / 1e6:.0f} ms)"
        level = logging.INFO if out is OutputState.ACTIVE or reason in (
            Reason.STARTING, Reason.NO_CONTROLLER, Reason.NO_WRENCH, Reason.SHUTDOWN,
            Reason.NO_LINK) else logging.WARNING  # fmt: skip
        log.log(level, "output %s%s%s", out.value, f": {reason.value}" if reason.value else "",
                detail)  # fmt: skip
        self.output, self.reason = out, reason
        return True

    def _evaluate(self, now: int, changed: bool) -> Step:
        changed = self._check_link(now) or changed
        was = self.output
        out, reason = self._decide(now)
        changed = self._transition(out, reason, now) or changed
        if out is OutputState.STOPPED:
            return Step(status_changed=changed)
        if out is OutputState.NEUTRAL:
            if was is not OutputState.NEUTRAL:  # entering neutral: at once, and recorded
                return self._send(self._neutral, now, publish=self._neutral_record(),
                                  changed=changed)  # fmt: skip
            cmd = self._neutral
        else:
            assert self._cmd is not None
            cmd = self._cmd
        if self._last_send_ns is None or now - self._last_send_ns >= self._resend_ns:
            return self._send(cmd, now, publish=None, changed=changed)
        return Step(status_changed=changed)

    def _neutral_record(self) -> ThrusterCommand:
        return self._neutral.thruster_command(self._state_stamp_ns, dry_run=self.dry_run)

    def _send(self, cmd: ActuatorCommand, now: int, *, publish: ThrusterCommand | None,
              changed: bool) -> Step:  # fmt: skip
        self._last_send_ns = now
        self._resend_ns = self._period_ns
        if self.dry_run:
            return Step(publish=publish, status_changed=changed)
        self.commands_sent += 1
        return Step(send=cmd.messages, publish=publish, status_changed=changed)


# === 4. transport: the only code that touches pymavlink ========================================


class LinkError(RuntimeError):
    """The MAVLink connection could not be opened or used; the message says which and why."""


class Link(Protocol):
    """What the service needs of a MAVLink connection (MavlinkLink; a fake in tests)."""

    def receive(self, timeout: float) -> list[Any]:
        """Messages that arrived (pymavlink message objects), waiting up to ``timeout`` s."""
        ...

    def send_heartbeat(self) -> None: ...

    def send_actuators(
        self, target: tuple[int, int], messages: Sequence[ActuatorMessage]
    ) -> None: ...

    def send_command(self, target: tuple[int, int], command: int, params: Sequence[float],
                     confirmation: int) -> None: ...  # fmt: skip

    def send_param_request(self, target: tuple[int, int], name: str) -> None:
        """PARAM_REQUEST_READ of ``name``."""
        ...

    def close(self) -> None: ...


def mavutil_v2() -> Any:
    """pymavlink's mavutil with the MAVLink 2 ardupilotmega dialect.

    pymavlink picks its dialect module from the MAVLINK20 environment variable when the dialect
    is set, so it is set here, when a link is opened, and not at import.
    """
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    mavutil.set_dialect("ardupilotmega")
    return mavutil


STALL_S: Final = 0.5
"""A MAVLink receive that returns this much later than its timeout, or comes this long after
the previous one: this process was stopped or starved, and what queued meanwhile is stale."""


class MavlinkLink:
    """A pymavlink connection (udpin, udpout, tcp, serial) speaking MAVLink 2 as a GCS.

    Sends are serialised by a lock (pymavlink's encoder is not thread-safe); ``receive`` is
    called from one thread only. After a stall of the process (``STALL_S``: SIGSTOP, a frozen
    VM, swapping) ``receive`` drops every message queued meanwhile instead of returning it:
    seconds-old heartbeats and telemetry would otherwise come out in a burst, published as
    states (the controller answering each) and mistaken for the vehicle's present.
    """

    def __init__(self, settings: MavlinkSettings, *, clock: Clock | None = None) -> None:
        self._mavutil = mavutil_v2()
        try:
            self._conn = self._mavutil.mavlink_connection(
                settings.connection, baud=settings.baud, source_system=settings.system_id,
                source_component=settings.component_id, dialect="ardupilotmega",
                robust_parsing=True,
            )  # fmt: skip
        except (OSError, ValueError) as e:
            msg = f"cannot open MAVLink connection {settings.connection!r}: {e}"
            raise LinkError(msg) from None
        self._mav = self._conn.mav
        self._lock = threading.Lock()
        self._fd: int | None = getattr(self._conn, "fd", None)
        self._clock: Clock = clock or MonotonicClock()
        self._last_ns: int | None = None  # when receive last returned
        self.stalls = 0
        self.dropped_after_stall = 0

    def receive(self, timeout: float) -> list[Any]:
        t_in = self._clock.now_ns()
        try:
            return self._receive(timeout, t_in)
        finally:
            self._last_ns = self._clock.now_ns()

    def _receive(self, timeout: float, t_in: int) -> list[Any]:
        if self._fd is not None:
            try:
                ready, _, _ = select.select([self._fd], [], [], timeout)
            except (OSError, ValueError):
                return []
            if not ready:
                return []
        stall_ns = int(STALL_S * 1e9)
        late = self._clock.now_ns() - t_in - int(timeout * 1e9)
        gap = t_in - self._last_ns if self._last_ns is not None else 0
        if max(late, gap) > stall_ns:
            dropped = 0
            while dropped < 100_000 and self._conn.recv_msg() is not None:
                dropped += 1
            self.stalls += 1
            self.dropped_after_stall += dropped
            log.warning("this process stalled for %.1f s: dropped the %d MAVLink messages queued "
                        "meanwhile", max(late, gap) / 1e9, dropped)  # fmt: skip
            return []
        out: list[Any] = []
        for _ in range(256):  # bounded: never starve the caller
            m = self._conn.recv_msg()
            if m is None:
                break
            out.append(m)
        return out

    def send_heartbeat(self) -> None:
        with self._lock:
            self._mav.heartbeat_send(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE)

    def send_actuators(self, target: tuple[int, int], messages: Sequence[ActuatorMessage]) -> None:
        system, component = target
        with self._lock:
            for m in messages:
                if isinstance(m, ManualControlOut):
                    self._mav.manual_control_send(system, m.x, m.y, m.z, m.r, 0, 0,
                                                  m.extensions, m.s, m.t)
                else:
                    self._mav.rc_channels_override_send(system, component, *m.channels)

    def send_command(self, target: tuple[int, int], command: int, params: Sequence[float],
                     confirmation: int) -> None:  # fmt: skip
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        with self._lock:
            self._mav.command_long_send(target[0], target[1], command, confirmation, *p[:7])

    def send_param_request(self, target: tuple[int, int], name: str) -> None:
        with self._lock:
            self._mav.param_request_read_send(target[0], target[1], name.encode(), -1)

    def close(self) -> None:
        with self._lock:
            self._conn.close()


# === 5. the service ============================================================================


@dataclass(slots=True)
class _Stats:
    latencies_ns: list[int] = field(default_factory=list)
    send_errors: int = 0
    started_ns: int = 0

    def as_dict(self, core: BridgeCore, fusion: TelemetryFusion, now: int) -> dict[str, Any]:
        lat = np.array(self.latencies_ns, dtype=np.float64) / 1e3

        def pct(p: float) -> float | None:
            return float(np.percentile(lat, p)) if lat.size else None

        return {
            "states_published": core.states_published, "wrenches": core.wrenches,
            "commands_sent": core.commands_sent, "link_losses": core.link_losses,
            "send_errors": self.send_errors, "autopilot_reboots": fusion.reboots,
            "wrench_to_send_us_p50": pct(50), "wrench_to_send_us_p99": pct(99),
            "wrench_to_send_us_max": pct(100), "wall_time_s": (now - self.started_ns) / 1e9,
            "rejected_total": core.rejects.total,
            "rejected": dict(zip(*core.rejects.as_lists(), strict=True)),
        }  # fmt: skip


class _Throttle:
    """At most one log line per ``every_ns`` for one kind of repeated warning."""

    def __init__(self, every_ns: int = 1_000_000_000) -> None:
        self._every = every_ns
        self._next = 0
        self.suppressed = 0

    def ok(self, now: int) -> bool:
        if now >= self._next:
            self._next = now + self._every
            return True
        self.suppressed += 1
        return False


_MAX_LATENCIES: Final = 200_000


class BridgeService:
    """The bridge process's body: ``run(stop)`` connects, sets up, serves, shuts down.

    Args:
        config: the validated configuration.
        session: an open Zenoh session.
        clock: the monotonic clock (injected for tests).
        link: a Link (default: a MavlinkLink opened by ``run`` from ``config.mavlink``).
    """

    def __init__(self, config: BridgeConfig, session: Any, *, clock: Clock | None = None,
                 link: Link | None = None) -> None:  # fmt: skip
        import zenoh

        self.cfg = config
        self.clock: Clock = clock or MonotonicClock()
        self.mapper = make_mapper(config.vehicle, config.output)
        mv = config.mavlink
        self.core = BridgeCore(mapper=self.mapper, output=config.output,
                               heartbeat_timeout=mv.heartbeat_timeout, flight_mode=mv.flight_mode,
                               dry_run=config.dry_run,
                               require_mode=mv.set_mode and not config.dry_run,
                               require_position=True,
                               await_setup=mv.preflight)  # fmt: skip
        self.fusion = TelemetryFusion(config.telemetry)
        self.stats = _Stats(started_ns=self.clock.now_ns())
        self._lock = threading.Condition()
        self._acks: dict[int, int] = {}
        self._link = link
        self._target: tuple[int, int] = (config.mavlink.target_system,
                                         config.mavlink.target_component)  # fmt: skip
        self._armed_by_us = False
        self.preflight: Preflight | None = None
        self.check_only = False
        self._version: int | None = None
        self._params: dict[str, float] = {}
        self._position_said = False
        self._threads: list[threading.Thread] = []
        self._halt = threading.Event()  # stops the output and housekeeping threads
        self._rx_halt = threading.Event()
        self._warn = {k: _Throttle() for k in ("wrench", "telemetry", "send", "disarmed",
                                                "foreign")}  # fmt: skip
        self._session = session
        keys = config.keys
        reliable = {"congestion_control": zenoh.CongestionControl.BLOCK,
                    "reliability": zenoh.Reliability.RELIABLE}  # fmt: skip
        self._state_pub = session.declare_publisher(keys.state, express=True, **reliable)
        self._state_source = source_info(self._state_pub)
        self.sources = SourceFollower((Role.CONTROLLER,))
        self._thrusters_pub = session.declare_publisher(keys.thrusters, express=True, **reliable)
        self._status_pub = session.declare_publisher(status_key(keys), **reliable)
        liveliness = session.liveliness()
        # Newest wrench wins: if mapping ever falls behind the wrench rate, the ones it could not
        # get to are dropped instead of queued (latency stays one mapping, not a growing backlog).
        self._wrench_sub = session.declare_subscriber(keys.wrench, zenoh.handlers.RingChannel(1))
        self._subs = [
            liveliness.declare_subscriber(keys.alive(Role.CONTROLLER), self._on_controller,
                                          history=True),
            liveliness.declare_subscriber(f"{keys.alive(Role.CONTROLLER)}/*",
                                          self._on_controller_source, history=True),
        ]
        self._token: Any = None

    # --- Zenoh callbacks ---------------------------------------------------------------------
    def _wrench_loop(self) -> None:
        import zenoh

        handler = self._wrench_sub.handler
        while True:
            try:
                sample = handler.recv()
            except zenoh.ZError:
                return  # the subscriber was undeclared: shutting down
            self._on_wrench(sample)

    def _on_wrench(self, sample: Any) -> None:
        rx = self.clock.now_ns()
        source = sample_source(sample)
        if source != self.sources.followed:
            with self._lock:
                admitted = self.sources.admit(source)
                if not admitted.accepted:
                    self.core.rejects.add("foreign_wrench_source")
                    refused = self.sources.refused
            if not admitted.accepted:
                if refused == 1 or self._warn["foreign"].ok(rx):
                    log.warning("refused a wrench from a second source %s (following %s): %d "
                                "refused so far", source or "without source id",
                                self.sources.followed or "no source id", refused)  # fmt: skip
                return
            log.info("realising the wrenches of %s", source or "a source without id")
        try:
            w = Wrench.from_bytes(bytes(sample.payload))
            cmd = self.mapper.command(w.tau)
        except (EncodingError, ValueError) as e:
            reason = e.reason if isinstance(e, EncodingError) else "bad_command"
            with self._lock:
                self.core.rejects.add(reason)
                total = self.core.rejects.total
            if self._warn["wrench"].ok(rx):
                log.warning("rejected wrench (%d rejected so far): %s", total, e)
            return
        with self._lock:
            step = self.core.on_wrench(w.stamp_ns, cmd, self.clock.now_ns())
            self._apply(step)
        if step.send and len(self.stats.latencies_ns) < _MAX_LATENCIES:
            self.stats.latencies_ns.append(self.clock.now_ns() - rx)

    def _on_controller_source(self, sample: Any) -> None:
        import zenoh

        # no lock: a Zenoh thread a put under the lock may wait for (the follower queues it)
        self.sources.on_token(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

    def _on_controller(self, sample: Any) -> None:
        import zenoh

        alive = sample.kind == zenoh.SampleKind.PUT
        (log.info if alive else log.warning)("controller %s (%s)", "joined" if alive else "left",
                                             sample.key_expr)  # fmt: skip
        with self._lock:
            self._apply(self.core.on_controller(alive, self.clock.now_ns()))

    # --- MAVLink receive thread ----------------------------------------------------------------
    def _rx_loop(self, link: Link) -> None:
        handlers: dict[str, Callable[[Any, int], None]] = {
            "HEARTBEAT": self._on_heartbeat, "ATTITUDE_QUATERNION": self._on_attitude,
            "LOCAL_POSITION_NED": self._on_local_position, "ODOMETRY": self._on_odometry,
            "COMMAND_ACK": self._on_ack, "STATUSTEXT": self._on_statustext,
            "AUTOPILOT_VERSION": self._on_version, "PARAM_VALUE": self._on_param,
            "NAMED_VALUE_FLOAT": self._on_named_value,
        }  # fmt: skip
        while not self._rx_halt.is_set():
            try:
                msgs = link.receive(0.05)
            except (OSError, ValueError) as e:
                if self._warn["telemetry"].ok(self.clock.now_ns()):
                    log.warning("MAVLink receive failed: %s", e)
                self._rx_halt.wait(0.05)
                continue
            for m in msgs:
                handler = handlers.get(m.get_type())
                if handler is not None:
                    handler(m, self.clock.now_ns())

    def _from_vehicle(self, m: Any) -> bool:
        system, component = self._target
        return system != 0 and m.get_srcSystem() == system and m.get_srcComponent() == component

    def _on_heartbeat(self, m: Any, now: int) -> None:
        hb = heartbeat_of(m)
        if hb.mav_type == MAV_TYPE_GCS or hb.autopilot == MAV_AUTOPILOT_INVALID:
            return  # another GCS or a companion computer, not the autopilot
        with self._lock:
            system, component = self._target
            if hb.component != component or system not in (0, hb.system):
                return
            if system == 0:
                self._target = (hb.system, component)
            self._apply(self.core.on_heartbeat(hb, now))
            self._lock.notify_all()

    def _on_attitude(self, m: Any, now: int) -> None:
        if not self._from_vehicle(m):
            return
        try:
            st = self.fusion.on_attitude(attitude_of(m), now)
        except TelemetryError as e:
            self._telemetry_rejected(e, now)
            return
        if st is None:
            return
        with self._lock:
            if not self.core.publishing_states:
                return
            self.core.note_state(st.stamp_ns, now)
        self._state_pub.put(st.to_bytes(), source_info=self._state_source)

    def _on_local_position(self, m: Any, now: int) -> None:
        if self._from_vehicle(m):
            try:
                self.fusion.on_local_position(local_position_of(m), now)
            except TelemetryError as e:
                self._telemetry_rejected(e, now)
                return
            self._position(now)

    def _on_odometry(self, m: Any, now: int) -> None:
        if self._from_vehicle(m):
            try:
                self.fusion.on_odometry(odometry_of(m), now)
            except TelemetryError as e:
                self._telemetry_rejected(e, now)
                return
            self._position(now)

    def _position(self, now: int) -> None:
        with self._lock:
            self._apply(self.core.on_position(now))

    def _on_version(self, m: Any, now: int) -> None:
        if self._from_vehicle(m):
            with self._lock:
                self._version = int(m.flight_sw_version)
                self._lock.notify_all()

    def _on_param(self, m: Any, now: int) -> None:
        if not self._from_vehicle(m):
            return
        name = m.param_id if isinstance(m.param_id, str) else bytes(m.param_id).decode()
        value = float(m.param_value)
        if math.isfinite(value):
            with self._lock:
                self._params[name.rstrip("\x00")] = value
                self._lock.notify_all()

    def _on_named_value(self, m: Any, now: int) -> None:
        if not self._from_vehicle(m):
            return
        name = m.name if isinstance(m.name, str) else bytes(m.name).decode()
        if name.rstrip("\x00") != "PilotGain" or not math.isfinite(m.value):
            return
        mapper = self.mapper
        if isinstance(mapper, PilotMapper) and mapper.setup is not None and (
                abs(float(m.value) - mapper.gain) > 1e-6):  # fmt: skip
            new = mapper.with_gain(float(m.value))
            with self._lock:
                self.mapper = new
                self.core.set_mapper(new)
            log.info("vehicle joystick gain %.2f -> %.2f: MANUAL_CONTROL follows it",
                     mapper.gain, new.gain)  # fmt: skip

    def _telemetry_rejected(self, e: TelemetryError, now: int) -> None:
        with self._lock:
            self.core.rejects.add(e.reason)
        if self._warn["telemetry"].ok(now):
            log.warning("rejected telemetry: %s", e)

    def _on_ack(self, m: Any, now: int) -> None:
        if not self._from_vehicle(m):
            return
        target = getattr(m, "target_system", 0)
        if target not in (0, self.cfg.mavlink.system_id):
            return  # an answer to another GCS
        with self._lock:
            self._acks[int(m.command)] = int(m.result)
            self._lock.notify_all()

    def _on_statustext(self, m: Any, now: int) -> None:
        if self._from_vehicle(m):
            text = m.text if isinstance(m.text, str) else bytes(m.text).decode(errors="replace")
            log.info("vehicle says: %s", text.rstrip("\x00"))

    # --- output and housekeeping threads ---------------------------------------------------------
    def _apply(self, step: Step) -> None:
        """Carry out a core Step; the caller holds the lock."""
        if step.send and self._link is not None:
            try:
                self._link.send_actuators(self._target, step.send)
            except OSError as e:
                self.stats.send_errors += 1
                if self._warn["send"].ok(self.clock.now_ns()):
                    log.error("sending to the vehicle failed: %s", e)
        if step.publish is not None:
            self._thrusters_pub.put(step.publish.to_bytes())
        if step.status_changed:
            self._status_pub.put(self.core.status(self.clock.now_ns()).to_bytes())

    def _output_loop(self) -> None:
        while not self._halt.is_set():
            now = self.clock.now_ns()
            with self._lock:
                self._apply(self.core.tick(now))
                deadline = self.core.deadline(now)
            if self.clock.sleep_until(deadline, self._halt):
                return

    def _housekeeping_loop(self) -> None:
        hb_period = int(1e9 / self.cfg.mavlink.heartbeat_rate_hz)
        status_period = int(1e9 / self.cfg.status_rate_hz)
        now = self.clock.now_ns()
        next_hb = next_status = now
        while not self._halt.is_set():
            now = self.clock.now_ns()
            if now >= next_hb and self._link is not None:
                try:
                    self._link.send_heartbeat()
                except OSError as e:
                    if self._warn["send"].ok(now):
                        log.error("sending our heartbeat failed: %s", e)
                next_hb += hb_period
            if now >= next_status:
                with self._lock:
                    status = self.core.status(now)
                    hb = self.core.vehicle
                    running = self.core.ready and not self.cfg.dry_run
                self._status_pub.put(status.to_bytes())
                if running and hb is not None and not hb.armed and self._warn["disarmed"].ok(now):
                    log.warning("the vehicle is disarmed: commands have no effect until armed")
                next_status += status_period
            if self.clock.sleep_until(min(next_hb, next_status), self._halt):
                return

    def _start(self, target: Callable[[], None], name: str) -> None:
        t = threading.Thread(target=target, name=name, daemon=True)
        t.start()
        self._threads.append(t)

    # --- start-up ---------------------------------------------------------------------------------
    def _wait(self, pred: Callable[[], bool], timeout: float | None, stop: threading.Event) -> bool:
        """Wait (lock held by the caller's ``with``) until ``pred()``; False on timeout or stop."""
        deadline = None if timeout is None else self.clock.now_ns() + int(timeout * 1e9)
        while not pred():
            if stop.is_set():
                return False
            left = 0.1 if deadline is None else (deadline - self.clock.now_ns()) / 1e9
            if left <= 0:
                return False
            self._lock.wait(min(left, 0.1))
        return True

    def _command(self, command: int, params: Sequence[float], what: str,
                 stop: threading.Event) -> int | None:  # fmt: skip
        """Send a COMMAND_LONG until its COMMAND_ACK arrives; the result, or None (no answer)."""
        mv = self.cfg.mavlink
        assert self._link is not None
        for attempt in range(mv.command_retries):
            with self._lock:
                self._acks.pop(command, None)
                target = self._target
            self._link.send_command(target, command, params, attempt)
            with self._lock:
                got = self._wait(lambda: command in self._acks, mv.command_timeout, stop)
                result = self._acks.pop(command, None) if got else None
                if result == MAV_RESULT_IN_PROGRESS:  # the final answer follows
                    got = self._wait(lambda: command in self._acks, mv.command_timeout * 5, stop)
                    result = self._acks.pop(command, None) if got else None
            if result is not None:
                return result
            if stop.is_set():
                return None
            log.warning("%s: no COMMAND_ACK within %.1f s (attempt %d of %d)", what,
                        mv.command_timeout, attempt + 1, mv.command_retries)  # fmt: skip
        return None

    def _verify(self, pred: Callable[[VehicleHeartbeat], bool], stop: threading.Event) -> bool:
        """Wait for a heartbeat satisfying ``pred`` (a few heartbeat periods)."""
        timeout = max(3.0, 3.0 / self.cfg.mavlink.heartbeat_rate_hz)
        with self._lock:
            return self._wait(lambda: self.core.vehicle is not None and pred(self.core.vehicle),
                              timeout, stop)  # fmt: skip

    def _set_mode(self, stop: threading.Event) -> bool:
        mode = self.cfg.mavlink.flight_mode
        with self._lock:
            hb = self.core.vehicle
        if hb is not None and hb.custom_mode == mode:
            log.info("vehicle already in flight mode %d", mode)
            return True
        if not self.cfg.mavlink.set_mode:
            log.warning("vehicle in flight mode %s, not %d (set_mode = false: left as is)",
                        hb.custom_mode if hb else "?", mode)  # fmt: skip
            return True
        result = self._command(MAV_CMD_DO_SET_MODE, [MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode],
                               f"set flight mode {mode}", stop)  # fmt: skip
        if result != MAV_RESULT_ACCEPTED:
            log.error("set flight mode %d: %s", mode, _result_text(result))
            return False
        if not self._verify(lambda h: h.custom_mode == mode, stop):
            log.error("set flight mode %d: accepted, but the heartbeat does not show it", mode)
            return False
        log.info("flight mode %d set and verified", mode)
        return True

    def _arm(self, arm: bool, stop: threading.Event) -> bool:
        what = "arm" if arm else "disarm"
        with self._lock:
            hb = self.core.vehicle
        if hb is not None and hb.armed == arm:
            log.info("vehicle already %sed", what)
            return True
        result = self._command(MAV_CMD_COMPONENT_ARM_DISARM, [1.0 if arm else 0.0], what, stop)
        if result != MAV_RESULT_ACCEPTED:
            log.error("%s: %s", what, _result_text(result))
            return False
        if not self._verify(lambda h: h.armed == arm, stop):
            log.error("%s: accepted, but the heartbeat does not show it", what)
            return False
        log.info("vehicle %sed (verified from its heartbeat)", what)
        return True

    def _request_rates(self, stop: threading.Event) -> None:
        tm = self.cfg.telemetry
        if tm.request_rate_hz <= 0:
            return
        ids = {"ATTITUDE_QUATERNION": MSG_ID_ATTITUDE_QUATERNION,
               "LOCAL_POSITION_NED": MSG_ID_LOCAL_POSITION_NED}  # fmt: skip
        if tm.position_source is not PositionSource.LOCAL_POSITION_NED:
            ids["ODOMETRY"] = MSG_ID_ODOMETRY
        interval_us = 1e6 / tm.request_rate_hz
        for name, msg_id in ids.items():
            result = self._command(MAV_CMD_SET_MESSAGE_INTERVAL, [msg_id, interval_us],
                                   f"stream {name} at {tm.request_rate_hz:g} Hz", stop)  # fmt: skip
            if result == MAV_RESULT_ACCEPTED:
                log.info("%s requested at %g Hz", name, tm.request_rate_hz)
            elif msg_id != MSG_ID_ODOMETRY or tm.position_source is PositionSource.ODOMETRY:
                log.warning("%s at %g Hz: %s (telemetry may come slower)", name,
                            tm.request_rate_hz, _result_text(result))  # fmt: skip

    def _setup(self, stop: threading.Event) -> int:
        mv = self.cfg.mavlink
        log.info("waiting for the vehicle's heartbeat on %s", mv.connection)
        with self._lock:
            found = self._wait(lambda: self.core.link is LinkState.UP,
                               mv.connect_timeout or None, stop)  # fmt: skip
        if not found:
            if stop.is_set():
                return 0
            log.error("no vehicle heartbeat on %s within %.0f s", mv.connection, mv.connect_timeout)
            return 1
        code = self._run_preflight(stop)
        if code is not None:
            return code
        self._request_rates(stop)
        if self.cfg.dry_run:
            log.info("dry run: flight mode and arming left as they are; nothing will be sent")
        else:
            if not self._set_mode(stop):
                return 1
            if self.cfg.arm:
                if not self._arm(True, stop):
                    return 1
                self._armed_by_us = True
        with self._lock:
            self._apply(self.core.set_ready(self.clock.now_ns()))
            if self.core.reason is Reason.NO_POSITION and not self._position_said:
                self._position_said = True
                log.warning("no position from the vehicle (LOCAL_POSITION_NED or ODOMETRY): "
                            "ArduSub sends it only when its EKF has a position (a DVL or other "
                            "positioning, and an origin set). No state is published and the "
                            "outputs stay neutral until it comes")  # fmt: skip
        keys = self.cfg.keys
        self._source_token = self._session.liveliness().declare_token(
            keys.alive_source(Role.BRIDGE, self._session.zid()))
        self._token = self._session.liveliness().declare_token(keys.alive(Role.BRIDGE))
        log.info("ready: %s output at %g Hz, wrench timeout %g s%s", self.cfg.output.mode.value,
                 self.cfg.output.rate_hz, self.cfg.output.wrench_timeout,
                 " (dry run)" if self.cfg.dry_run else "")  # fmt: skip
        return 0

    def _read_vehicle(self, stop: threading.Event) -> tuple[int | None, dict[str, float]]:
        """AUTOPILOT_VERSION and the parameters the mapping depends on (PARAM_REQUEST_READ, the
        missing ones asked again up to ``command_retries`` times)."""
        mv = self.cfg.mavlink
        for command, params in ((MAV_CMD_REQUEST_MESSAGE, [MSG_ID_AUTOPILOT_VERSION]),
                                (MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, [1.0])):  # fmt: skip
            result = self._command(command, params, "request AUTOPILOT_VERSION", stop)
            with self._lock:
                if result == MAV_RESULT_ACCEPTED and self._wait(
                        lambda: self._version is not None, mv.command_timeout, stop):  # fmt: skip
                    break
        with self._lock:
            version = self._version
        gen = generation_of(version_text(version)) if version is not None else "4.6"
        names = parameters_to_read(gen, self.mapper.n_thrusters)
        needed = [k for k in names if k not in OPTIONAL_PARAMETERS]
        assert self._link is not None
        for attempt in range(mv.command_retries):
            with self._lock:
                # a name this firmware lacks is never answered: those are asked once
                missing = [k for k in (names if attempt == 0 else needed)
                           if k not in self._params]  # fmt: skip
                target = self._target
            if not missing:
                break
            for k in missing:
                self._link.send_param_request(target, k)
            with self._lock:
                self._wait(lambda: all(k in self._params for k in needed), mv.command_timeout,
                           stop)  # fmt: skip
        with self._lock:
            return version, dict(self._params)

    def _run_preflight(self, stop: threading.Event) -> int | None:
        """Read the vehicle back and build the mapping from it; an exit code to stop with, or
        None to go on."""
        if not self.cfg.mavlink.preflight:
            log.warning("preflight off (mavlink.preflight = false): the mapping assumes the "
                        "vehicle is set up as the README says")  # fmt: skip
            return 0 if self.check_only else None
        version, params = self._read_vehicle(stop)
        if stop.is_set():
            return 0
        pre = assess(version, params, self.cfg)
        self.preflight = pre
        for line in pre.report().splitlines():
            (log.info if pre.ok or "REFUSED" not in line else log.error)("%s", line)
        if self.check_only:
            print(pre.report(), flush=True)
            return 0 if pre.ok else 1
        if not pre.ok:
            if self.cfg.dry_run:
                log.error("dry run goes on with the assumed mapping; the vehicle would be refused")
                return None
            log.error("refusing to drive this vehicle: the model cannot represent it (above)")
            return 1
        assert pre.setup is not None
        mapper = make_mapper(self.cfg.vehicle, self.cfg.output, pre.setup)
        with self._lock:
            self.mapper = mapper
            self.core.set_mapper(mapper)
        return None

    def _shutdown(self) -> int:
        """Neutral, then disarm if we armed; returns the exit code."""
        with self._lock:
            step = self.core.shutdown(self.clock.now_ns())
            self._apply(step)
        if step.send:
            self._halt.wait(1.0 / self.cfg.output.rate_hz)
            with self._lock:
                if self.core.link is LinkState.UP:  # again, in case a datagram was lost
                    self._apply(Step(send=step.send))
        self._halt.set()
        code = 0
        if self._armed_by_us:
            with self._lock:
                up = self.core.link is LinkState.UP
            if not up:
                log.error("cannot disarm: the MAVLink link is down (the vehicle's pilot-input "
                          "failsafe disarms it)")  # fmt: skip
                code = 1
            elif not self._arm(False, threading.Event()):
                log.error("disarm failed: disarm the vehicle by hand")
                code = 1
        return code

    def run(self, stop: threading.Event) -> int:
        """Connect, set up, serve until ``stop``, shut down. Returns the exit code.

        0: clean stop (SIGINT/SIGTERM); 1: no vehicle, a command refused, or disarm failed.
        """
        if self._link is None:
            try:
                self._link = MavlinkLink(self.cfg.mavlink, clock=self.clock)
            except LinkError as e:
                log.error("%s", e)
                return 1
        link = self._link
        t_rx = threading.Thread(target=self._rx_loop, args=(link,), name="mavlink-rx", daemon=True)
        t_rx.start()
        t_wrench = threading.Thread(target=self._wrench_loop, name="wrench", daemon=True)
        t_wrench.start()
        self._start(self._housekeeping_loop, "housekeeping")
        self._start(self._output_loop, "output")
        try:
            code = self._setup(stop)
            if code == 0 and not stop.is_set() and not self.check_only:
                stop.wait()
            code = max(code, self._shutdown())
        finally:
            self._wrench_sub.undeclare()
            t_wrench.join(5.0)
            self._halt.set()
            for t in self._threads:
                t.join(5.0)
            with self._lock:
                self._status_pub.put(self.core.status(self.clock.now_ns()).to_bytes())
            self._rx_halt.set()
            t_rx.join(5.0)
            if self._token is not None:
                self._token.undeclare()
            link.close()
        log.info("bridge done: %d states, %d wrenches, %d commands sent, %d rejected",
                 self.core.states_published, self.core.wrenches, self.core.commands_sent,
                 self.core.rejects.total)  # fmt: skip
        return code

    def summary(self) -> dict[str, Any]:
        with self._lock:
            out = self.stats.as_dict(self.core, self.fusion, self.clock.now_ns())
            out["wrench_sources"] = self.sources.summary()
            return out

    def write_summary(self, path: str | Path) -> None:
        """Write the run's figures as JSON."""
        Path(path).write_text(json.dumps(self.summary(), indent=2))


def _result_text(result: int | None) -> str:
    if result is None:
        return "no COMMAND_ACK"
    return f"refused with MAV_RESULT_{MAV_RESULT_NAMES.get(result, str(result))}"
