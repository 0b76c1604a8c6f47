"""A simulated ArduSub-like vehicle on MAVLink (pymavlink over UDP): the MAVLink bridge's test peer.

Run: ``python -m hil.ardusub_sim --connection udpout:127.0.0.1:14551 --scenario pitch90``.

What it copies from ArduSub (4.x, frame VECTORED_6DOF), as far as a MAVLink peer can tell:

- HEARTBEAT at 1 Hz: MAV_TYPE_SUBMARINE, MAV_AUTOPILOT_ARDUPILOTMEGA, base_mode with
  CUSTOM_MODE_ENABLED and SAFETY_ARMED when armed, custom_mode = the flight mode.
- COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE and
  MAV_CMD_SET_MESSAGE_INTERVAL, and the SET_MODE message, each answered with a COMMAND_ACK
  (SET_MODE's ack carries command 11, as ArduPilot's does).
- Pilot input only from SYSID_MYGCS (``--gcs-sysid``, 255): MANUAL_CONTROL goes through
  ArduSub's ``transform_manual_control_to_rc_override`` (joystick gain, integer PWM; it also
  writes the pitch and roll trims, 1500, to channels 1 and 2), RC_CHANNELS_OVERRIDE sets
  channels directly (UINT16_MAX: leave alone, 0: release). An override expires after
  RC_OVERRIDE_TIME (3 s).
- MANUAL mode (19): channels 1..6 (pitch, roll, throttle, yaw, forward, lateral) -> pilot inputs
  -> the VECTORED_6DOF mixer (``bridge.ardusub.mix``) -> PWM 1500 + 400 out, truncated to whole
  us. Other modes and disarmed: every motor at 1500 us. ``--outputs passthrough``: motor i takes
  RC channel ``--passthrough-channels[i]`` directly while armed (SERVOn_FUNCTION = RCINx).
- The pilot-input failsafe (FS_PILOT_INPUT = disarm): ``--fs-pilot-timeout`` s (3) without pilot
  input -> neutral controls, STATUSTEXT "Lost manual control", disarm; once per loss.
- PWM -> thrust by the T200 table at ``--voltage``, along sense_i e_i (the sense ArduSub's frame
  implies for the geometry, ``bridge.ardusub.ardusub_sense``), thrusts -> wrench by the vehicle
  file's configuration matrix, integrated by the project's plant model (``PeriodStepper``) in
  real time on the monotonic clock, ``--physics-rate`` steps per second, the wrench held over a
  step. Telemetry: ATTITUDE_QUATERNION, LOCAL_POSITION_NED and SERVO_OUTPUT_RAW at their rates
  (changed by SET_MESSAGE_INTERVAL), time_boot_ms from the process start.

Tests watch it through ``--monitor HOST:PORT`` (one JSON datagram per event, with its monotonic
time: outputs changed, armed, disarmed, mode, failsafe, ignored input, and with
``--monitor-inputs`` every pilot input taken; ``SimMonitor`` receives them) and ``--summary
FILE.json`` (counts and the final state, written at exit).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import logging
import queue
import select
import socket
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, Final

import numpy as np

from bridge.ardusub import Mixer, inputs_from_rc_override, mix, motor_pwm
from bridge.service import mavutil_v2
from interfaces.arrays import Vec, Vec6
from interfaces.cli import setup_logging, stop_on_signals
from interfaces.clock import Clock, MonotonicClock
from interfaces.errors import ConfigError
from interfaces.quaternion import rotation_matrix
from interfaces.scenario import load_scenario
from interfaces.t200 import PWM_NEUTRAL, T200Curve, t200_curve
from interfaces.vehicle import VehicleParams, load_vehicle
from plant_service.integrate import PeriodStepper

__all__ = [
    "ArduSubSim",
    "Outputs",
    "SimConfig",
    "SimMonitor",
    "free_udp_port",
    "main",
    "manual_mode_pwm",
    "motor_wrench",
    "rc_from_manual_control",
]

log = logging.getLogger("ardusub-sim")

MANUAL: Final = 19
ARDUSUB_MODES: Final = frozenset({0, 1, 2, 3, 4, 7, 9, 16, 19})
"""STABILIZE, ACRO, ALT_HOLD, AUTO, GUIDED, CIRCLE, SURFACE, POSHOLD, MANUAL."""

MAV_TYPE_GCS: Final = 6
MAV_TYPE_SUBMARINE: Final = 12
MAV_AUTOPILOT_ARDUPILOTMEGA: Final = 3
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: Final = 1
MAV_MODE_FLAG_STABILIZE_ENABLED: Final = 16
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED: Final = 64
MAV_MODE_FLAG_SAFETY_ARMED: Final = 128
MAV_STATE_STANDBY: Final = 3
MAV_STATE_ACTIVE: Final = 4
MAV_STATE_CRITICAL: Final = 5
MAV_CMD_DO_SET_MODE: Final = 176
MAV_CMD_COMPONENT_ARM_DISARM: Final = 400
MAV_CMD_SET_MESSAGE_INTERVAL: Final = 511
MSG_ID_SET_MODE: Final = 11
MSG_ID_ATTITUDE_QUATERNION: Final = 31
MSG_ID_LOCAL_POSITION_NED: Final = 32
MSG_ID_SERVO_OUTPUT_RAW: Final = 36
MAV_RESULT_ACCEPTED: Final = 0
MAV_RESULT_DENIED: Final = 2
MAV_RESULT_UNSUPPORTED: Final = 3
MAV_SEVERITY_CRITICAL: Final = 2
MAV_SEVERITY_INFO: Final = 6
RC_IGNORE: Final = 65535
RC_CHANNELS: Final = 18


class Outputs(StrEnum):
    """How the motor outputs are driven."""

    MIXER = "mixer"
    """ArduSub's VECTORED_6DOF mixer of the pilot inputs, in MANUAL mode."""
    PASSTHROUGH = "passthrough"
    """Motor i = RC channel passthrough_channels[i] (SERVOn_FUNCTION = RCINx), while armed."""


@dataclass(frozen=True, slots=True)
class SimConfig:
    """The simulated vehicle.

    Attributes:
        connection: pymavlink connection string (``udpout:HOST:PORT`` to a GCS listening).
        vehicle: the plant and its thrusters.
        voltage: T200 supply voltage, V.
        physics_rate_hz: plant steps per second; plant_step: RK4 internal step, s.
        current: constant current, NED, m/s (3,); eta0 (7,), nu0 (6,): initial state.
        system_id, component_id: the vehicle's MAVLink ids (SYSID_THISMAV 1, autopilot 1).
        gcs_sysid: SYSID_MYGCS: the only system whose pilot input is taken.
        joystick_gain: ArduSub's joystick gain (JS_GAIN_DEFAULT).
        fs_pilot_timeout: FS_PILOT_TIMEOUT, s; 0 disables the pilot-input failsafe.
        override_timeout: RC_OVERRIDE_TIME, s.
        initial_mode: custom_mode at boot (ArduSub boots in MANUAL, 19).
        outputs, passthrough_channels: see :class:`Outputs`.
        attitude_hz, position_hz, servo_hz, heartbeat_hz: telemetry rates, Hz (0: off).
        monitor_inputs: also an "input" monitor event for every pilot input taken.
    """

    connection: str
    vehicle: VehicleParams
    voltage: float = 16.0
    physics_rate_hz: float = 200.0
    plant_step: float = 0.001
    current: Vec = field(default_factory=lambda: np.zeros(3))
    eta0: Vec = field(default_factory=lambda: np.array([0.0, 0, 0, 1, 0, 0, 0]))
    nu0: Vec = field(default_factory=lambda: np.zeros(6))
    system_id: int = 1
    component_id: int = 1
    gcs_sysid: int = 255
    joystick_gain: float = 1.0
    fs_pilot_timeout: float = 3.0
    override_timeout: float = 3.0
    initial_mode: int = MANUAL
    outputs: Outputs = Outputs.MIXER
    passthrough_channels: tuple[int, ...] = (1, 2, 3, 4, 5, 6, 7, 8)
    attitude_hz: float = 50.0
    position_hz: float = 50.0
    servo_hz: float = 10.0
    heartbeat_hz: float = 1.0
    monitor_inputs: bool = False


# --- ArduSub's arithmetic (pure) ----------------------------------------------------------------


def _int16(v: float) -> int:
    """C's float -> int16_t conversion (truncation toward zero), as ArduSub's constrain_int16."""
    return int(v)


def rc_from_manual_control(x: int, y: int, z: int, r: int, *, gain: float) -> tuple[int, ...]:
    """RC channels 1..6 (us) that ArduSub's joystick code makes of MANUAL_CONTROL x, y, z, r.

    ``transform_manual_control_to_rc_override`` without buttons and trims: channels 1, 2 (pitch,
    roll) at 1500; 3 (throttle) = z * 0.8 gain + (1500 - 400 gain); 4 (yaw), 5 (forward), 6
    (lateral) = 1500 + 0.4 gain * (r, x, y); each constrained to 1100..1900, truncated to whole us.
    """

    def c(v: float) -> int:
        return min(max(_int16(v), 1100), 1900)

    rpy_scale = 0.4 * gain
    throttle_scale = 0.8 * gain
    throttle_base = _int16(1500 - 500 * throttle_scale)
    x, y, r = (min(max(v, -1000), 1000) for v in (x, y, r))
    return (1500, 1500, c(z * throttle_scale + throttle_base), c(r * rpy_scale + 1500),
            c(x * rpy_scale + 1500), c(y * rpy_scale + 1500))  # fmt: skip


def manual_mode_pwm(channels: Sequence[int], mixer: Mixer) -> Vec:
    """Motor PWM (n,) in MANUAL mode from RC channels 1..6 (us): inputs, mixer, whole us."""
    return motor_pwm(mix(inputs_from_rc_override(list(channels[:6])), mixer), quantize=True)


def motor_wrench(pwm: Vec, curve: T200Curve, sense: Vec, B: Vec) -> Vec6:
    """Body wrench (6,), N and N m, of motor PWM (n,): B @ (sense * T200(pwm))."""
    forces: Vec = sense * curve.pwm_to_force(pwm)
    tau: Vec6 = B @ forces
    return tau


# --- the vehicle --------------------------------------------------------------------------------


@dataclass(slots=True)
class _Counts:
    received: dict[str, int] = field(default_factory=dict)
    mavlink1_frames: int = 0
    pilot_inputs: int = 0
    actuator_messages: int = 0
    ignored_inputs: int = 0
    gcs_heartbeats: int = 0
    gcs_types: set[int] = field(default_factory=set)
    commands: dict[str, int] = field(default_factory=dict)
    failsafes: int = 0
    physics_steps: int = 0
    late_steps: int = 0
    sent: dict[str, int] = field(default_factory=dict)


class ArduSubSim:
    """The simulated vehicle: ``run(stop)`` serves MAVLink and steps the plant until ``stop``.

    ``handle(msg, now)`` takes one pymavlink message; ``step(now)`` advances the plant one
    period and sends whatever telemetry is due. Single-threaded.
    """

    def __init__(self, cfg: SimConfig, *, clock: Clock | None = None,
                 monitor: tuple[str, int] | None = None) -> None:  # fmt: skip
        self.cfg = cfg
        self.clock: Clock = clock or MonotonicClock()
        self._boot_ns = self.clock.now_ns()
        mavutil = mavutil_v2()
        self._conn = mavutil.mavlink_connection(cfg.connection, source_system=cfg.system_id,
                                                source_component=cfg.component_id,
                                                dialect="ardupilotmega")  # fmt: skip
        self._mav = self._conn.mav
        self._fd: int | None = getattr(self._conn, "fd", None)
        self._B = cfg.vehicle.B_config
        self._mixer = Mixer.vectored_6dof(self._B)
        self._curve = t200_curve(cfg.voltage)
        self._period_s = 1.0 / cfg.physics_rate_hz
        self._stepper = PeriodStepper(cfg.vehicle, cfg.current, self._period_s, h=cfg.plant_step)
        self._x: list[float] = [*cfg.eta0.tolist(), *cfg.nu0.tolist()]
        n = self._B.shape[1]
        self._rc = [0] * RC_CHANNELS  # 0: no override
        self._rc_ns = [0] * RC_CHANNELS
        self._pwm = np.full(n, PWM_NEUTRAL)
        self._tau = np.zeros(6)
        self._tau_held: tuple[float, ...] = (0.0,) * 6  # over the period being integrated
        self.armed = False
        self.mode = cfg.initial_mode
        self._last_pilot_ns: int | None = None
        self._fs_active = False
        self.counts = _Counts()
        self._intervals_ns = {
            MSG_ID_ATTITUDE_QUATERNION: _interval_ns(cfg.attitude_hz),
            MSG_ID_LOCAL_POSITION_NED: _interval_ns(cfg.position_hz),
            MSG_ID_SERVO_OUTPUT_RAW: _interval_ns(cfg.servo_hz),
        }
        self._defaults = dict(self._intervals_ns)
        self._next_ns = {k: self._boot_ns for k in self._intervals_ns}
        self._hb_period = _interval_ns(cfg.heartbeat_hz) or 1_000_000_000
        self._next_hb = self._boot_ns
        self._monitor = monitor
        self._mon_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM) if monitor else None
        self._handlers: dict[str, Callable[[Any, int], None]] = {
            "HEARTBEAT": self._on_heartbeat, "MANUAL_CONTROL": self._on_manual_control,
            "RC_CHANNELS_OVERRIDE": self._on_rc_override, "COMMAND_LONG": self._on_command_long,
            "SET_MODE": self._on_set_mode,
        }  # fmt: skip

    # --- events out ---------------------------------------------------------------------------
    def _event(self, name: str, now: int, **fields: Any) -> None:
        if self._mon_sock is not None and self._monitor is not None:
            data = json.dumps({"event": name, "t_ns": now, **fields}).encode()
            with contextlib.suppress(OSError):
                self._mon_sock.sendto(data, self._monitor)

    def _send(self, name: str, fn: Callable[[], None]) -> None:
        fn()
        self.counts.sent[name] = self.counts.sent.get(name, 0) + 1

    def _text(self, severity: int, text: str) -> None:
        self._send("STATUSTEXT", lambda: self._mav.statustext_send(severity, text.encode()[:50]))

    def _ack(self, command: int, result: int, msg: Any) -> None:
        self._send("COMMAND_ACK", lambda: self._mav.command_ack_send(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    # --- state changes ----------------------------------------------------------------------------
    def _set_armed(self, armed: bool, now: int, why: str) -> None:
        if armed == self.armed:
            return
        self.armed = armed
        self._event("armed" if armed else "disarmed", now, reason=why)
        self._text(MAV_SEVERITY_INFO, f"{'Arming' if armed else 'Disarming'} motors ({why})")
        log.info("%s (%s)", "armed" if armed else "disarmed", why)
        self._update_outputs(now)

    def _update_outputs(self, now: int) -> None:
        """Recompute the motor PWM from the channels; an event when it changes."""
        n = self._pwm.size
        if not self.armed:
            pwm = np.full(n, PWM_NEUTRAL)
        elif self.cfg.outputs is Outputs.PASSTHROUGH:
            pwm = np.array([self._channel(c) for c in self.cfg.passthrough_channels], dtype=float)
            pwm = np.clip(pwm, 1100.0, 1900.0)
        elif self.mode == MANUAL:
            pwm = manual_mode_pwm([self._channel(c) for c in range(1, 7)], self._mixer)
        else:
            pwm = np.full(n, PWM_NEUTRAL)
        if not np.array_equal(pwm, self._pwm):
            self._pwm = pwm
            self._tau = motor_wrench(pwm, self._curve, self._mixer.sense, self._B)
            self._event("outputs", now, pwm=[int(p) for p in pwm],
                        neutral=bool(np.all(pwm == PWM_NEUTRAL)))  # fmt: skip

    def _channel(self, c: int) -> int:
        """RC channel c (1-based), us: its override, else neutral (no radio)."""
        v = self._rc[c - 1]
        return v if v else int(PWM_NEUTRAL)

    def _pilot_input(self, now: int, what: str) -> None:
        gap = (now - self._last_pilot_ns) / 1e9 if self._last_pilot_ns is not None else None
        self._last_pilot_ns = now
        self.counts.pilot_inputs += 1
        if self._fs_active:
            self._fs_active = False
            log.info("pilot input back")
        if self.cfg.monitor_inputs:
            self._event("input", now, message=what, gap=gap)

    def _ignored(self, what: str, m: Any, now: int) -> None:
        self.counts.ignored_inputs += 1
        if self.counts.ignored_inputs <= 5:
            self._event("ignored", now, message=what, sysid=m.get_srcSystem())

    # --- MAVLink in -------------------------------------------------------------------------------
    def handle(self, m: Any, now: int) -> None:
        name = m.get_type()
        self.counts.received[name] = self.counts.received.get(name, 0) + 1
        if m.get_msgbuf()[:1] == b"\xfe":  # MAVLink 1 magic (MAVLink 2: 0xfd)
            self.counts.mavlink1_frames += 1
        handler = self._handlers.get(name)
        if handler is not None:
            handler(m, now)

    def _on_heartbeat(self, m: Any, now: int) -> None:
        if m.type == MAV_TYPE_GCS:
            self.counts.gcs_heartbeats += 1
            self.counts.gcs_types.add(int(m.type))

    def _on_manual_control(self, m: Any, now: int) -> None:
        if m.get_srcSystem() != self.cfg.gcs_sysid:
            self._ignored("MANUAL_CONTROL", m, now)
            return
        if m.target != self.cfg.system_id:
            return
        channels = rc_from_manual_control(m.x, m.y, m.z, m.r, gain=self.cfg.joystick_gain)
        for i, v in enumerate(channels):
            self._rc[i], self._rc_ns[i] = v, now
        self.counts.actuator_messages += 1
        self._pilot_input(now, "MANUAL_CONTROL")
        self._update_outputs(now)

    def _on_rc_override(self, m: Any, now: int) -> None:
        if m.get_srcSystem() != self.cfg.gcs_sysid:
            self._ignored("RC_CHANNELS_OVERRIDE", m, now)
            return
        if m.target_system not in (0, self.cfg.system_id):
            return
        for c in range(1, RC_CHANNELS + 1):
            v = int(getattr(m, f"chan{c}_raw"))
            if v == RC_IGNORE or (c > 8 and v == 0):
                continue
            if c > 8 and v == RC_IGNORE - 1:
                v = 0  # "release" for channels 9..18
            self._rc[c - 1], self._rc_ns[c - 1] = v, now
        self.counts.actuator_messages += 1
        self._pilot_input(now, "RC_CHANNELS_OVERRIDE")
        self._update_outputs(now)

    def _on_command_long(self, m: Any, now: int) -> None:
        if m.target_system not in (0, self.cfg.system_id):
            return
        cmd = int(m.command)
        key = str(cmd)
        self.counts.commands[key] = self.counts.commands.get(key, 0) + 1
        if cmd == MAV_CMD_COMPONENT_ARM_DISARM:
            self._set_armed(m.param1 > 0.5, now, "command")
            self._ack(cmd, MAV_RESULT_ACCEPTED, m)
        elif cmd == MAV_CMD_DO_SET_MODE:
            self._ack(cmd, self._set_mode(int(m.param1), int(m.param2), now), m)
        elif cmd == MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = int(m.param1), float(m.param2)
            if msg_id not in self._intervals_ns:
                self._ack(cmd, MAV_RESULT_UNSUPPORTED, m)
                return
            if interval_us < 0:
                self._intervals_ns[msg_id] = 0
            elif interval_us == 0:
                self._intervals_ns[msg_id] = self._defaults[msg_id]
            else:
                self._intervals_ns[msg_id] = int(interval_us * 1000)
            self._next_ns[msg_id] = now
            self._ack(cmd, MAV_RESULT_ACCEPTED, m)
        else:
            self._ack(cmd, MAV_RESULT_UNSUPPORTED, m)

    def _on_set_mode(self, m: Any, now: int) -> None:
        if m.target_system != self.cfg.system_id:
            return
        # ArduPilot acks the SET_MODE message with "command" 11, its message id
        self._ack(MSG_ID_SET_MODE, self._set_mode(int(m.base_mode), int(m.custom_mode), now), m)

    def _set_mode(self, base_mode: int, mode: int, now: int) -> int:
        if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or mode not in ARDUSUB_MODES:
            return MAV_RESULT_DENIED
        if mode != self.mode:
            log.info("flight mode %d -> %d", self.mode, mode)
            self.mode = mode
            self._event("mode", now, custom_mode=mode)
            self._update_outputs(now)
        return MAV_RESULT_ACCEPTED

    # --- time steps -------------------------------------------------------------------------------
    def step(self, now: int) -> None:
        """The period ending at ``now``: integrate it with the wrench held from its start, then
        failsafe and override timeouts, then the telemetry due (the state at ``now``)."""
        self._x = self._stepper.advance(self._x, self._tau_held)
        self.counts.physics_steps += 1
        self._expire_overrides(now)
        self._failsafe(now)
        self._tau_held = tuple(self._tau.tolist())
        self._telemetry(now)

    def _expire_overrides(self, now: int) -> None:
        timeout = int(self.cfg.override_timeout * 1e9)
        expired = False
        for i in range(RC_CHANNELS):
            if self._rc[i] and now - self._rc_ns[i] > timeout:
                self._rc[i] = 0
                expired = True
        if expired:
            self._update_outputs(now)

    def _failsafe(self, now: int) -> None:
        if self.cfg.fs_pilot_timeout <= 0 or self._fs_active:
            return
        last = self._last_pilot_ns if self._last_pilot_ns is not None else self._boot_ns
        if now - last < int(self.cfg.fs_pilot_timeout * 1e9):
            return
        if not self.armed and self._last_pilot_ns is None:
            return  # nothing to protect yet; ArduSub would flag it, harmlessly
        self._fs_active = True
        self.counts.failsafes += 1
        self._text(MAV_SEVERITY_CRITICAL, "Lost manual control")
        log.warning("pilot-input failsafe: no input for %.1f s", (now - last) / 1e9)
        self._event("failsafe", now)
        self._rc = [0] * RC_CHANNELS  # set_neutral_controls
        self._update_outputs(now)
        self._set_armed(False, now, "failsafe")

    def _telemetry(self, now: int) -> None:
        boot_ms = (now - self._boot_ns) // 1_000_000
        x = self._x
        if now >= self._next_hb:
            self._heartbeat()
            self._next_hb += self._hb_period * max(1, (now - self._next_hb) // self._hb_period + 1)
        for msg_id, interval in self._intervals_ns.items():
            if interval <= 0 or now < self._next_ns[msg_id]:
                continue
            behind = (now - self._next_ns[msg_id]) // interval
            self._next_ns[msg_id] += interval * max(1, behind + 1)
            if msg_id == MSG_ID_ATTITUDE_QUATERNION:
                self._send("ATTITUDE_QUATERNION", functools.partial(
                    self._mav.attitude_quaternion_send, boot_ms, x[3], x[4], x[5], x[6], x[10],
                    x[11], x[12]))  # fmt: skip
            elif msg_id == MSG_ID_LOCAL_POSITION_NED:
                v_n = (rotation_matrix(np.array(x[3:7])) @ np.array(x[7:10])).tolist()
                self._send("LOCAL_POSITION_NED", functools.partial(
                    self._mav.local_position_ned_send, boot_ms, x[0], x[1], x[2], *v_n))
            else:
                pwm = [int(p) for p in self._pwm] + [0] * (16 - self._pwm.size)
                self._send("SERVO_OUTPUT_RAW", functools.partial(
                    self._mav.servo_output_raw_send, (boot_ms * 1000) & 0xFFFFFFFF, 0, *pwm[:16]))

    def _heartbeat(self) -> None:
        base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
        base |= MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.armed:
            base |= MAV_MODE_FLAG_SAFETY_ARMED
        status = MAV_STATE_CRITICAL if self._fs_active else (
            MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY)  # fmt: skip
        self._send("HEARTBEAT", lambda: self._mav.heartbeat_send(
            MAV_TYPE_SUBMARINE, MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode, status))

    # --- the loop ---------------------------------------------------------------------------------
    def receive(self, timeout: float) -> None:
        """Handle every message that arrives within ``timeout`` s (at least the pending ones)."""
        if self._fd is not None:
            try:
                ready, _, _ = select.select([self._fd], [], [], max(timeout, 0.0))
            except (OSError, ValueError):
                return
            if not ready:
                return
        for _ in range(256):
            m = self._conn.recv_msg()
            if m is None:
                return
            self.handle(m, self.clock.now_ns())

    def run(self, stop: threading.Event) -> int:
        """Real time on the monotonic clock until ``stop``; returns 0."""
        period = int(self._period_s * 1e9)
        start = self.clock.now_ns()
        k = 1
        self._telemetry(start)
        log.info("ArduSub sim up: system %d, mode %d, %s outputs, physics %g Hz on %s",
                 self.cfg.system_id, self.mode, self.cfg.outputs.value, self.cfg.physics_rate_hz,
                 self.cfg.connection)  # fmt: skip
        while not stop.is_set():
            t_k = start + k * period
            now = self.clock.now_ns()
            if now >= t_k:
                if now - t_k > 2 * period:  # fell behind (a loaded machine): skip, do not race
                    self.counts.late_steps += 1
                    k = (now - start) // period
                    t_k = start + k * period
                self.step(t_k)
                k += 1
                continue
            self.receive((t_k - now) / 1e9)
        return 0

    def summary(self) -> dict[str, Any]:
        c = self.counts
        return {
            "received": c.received, "mavlink1_frames": c.mavlink1_frames,
            "pilot_inputs": c.pilot_inputs,
            "actuator_messages": c.actuator_messages, "ignored_inputs": c.ignored_inputs,
            "gcs_heartbeats": c.gcs_heartbeats, "gcs_types": sorted(c.gcs_types),
            "commands": c.commands, "failsafes": c.failsafes, "physics_steps": c.physics_steps,
            "late_steps": c.late_steps, "sent": c.sent, "armed": self.armed, "mode": self.mode,
            "state": list(self._x),
        }  # fmt: skip

    def close(self) -> None:
        self._conn.close()
        if self._mon_sock is not None:
            self._mon_sock.close()


def _interval_ns(rate_hz: float) -> int:
    return round(1e9 / rate_hz) if rate_hz > 0 else 0


# --- the monitor's receiving end (tests) ---------------------------------------------------------


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class SimMonitor:
    """Receives the sim's ``--monitor`` datagrams: one JSON object per event, with ``t_ns``.

    A thread drains the socket as datagrams arrive (a full receive buffer would drop events);
    ``wait(pred, timeout)`` blocks on the queue until an event satisfies ``pred``. Every event
    received is kept in ``events``.
    """

    def __init__(self, host: str = "127.0.0.1") -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, 0))
        self._sock.settimeout(0.1)
        self.address = f"{host}:{self._sock.getsockname()[1]}"
        self.events: list[dict[str, Any]] = []
        self._q: queue.SimpleQueue[dict[str, Any]] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read, name="sim-monitor", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            self._q.put(json.loads(data))

    def wait(self, pred: Callable[[dict[str, Any]], bool], timeout: float = 20.0) -> dict[str, Any]:
        """The first new event for which ``pred`` holds; TimeoutError after ``timeout`` s."""
        clock = MonotonicClock()
        deadline = clock.now_ns() + int(timeout * 1e9)
        while True:
            left = (deadline - clock.now_ns()) / 1e9
            try:
                event = self._q.get(timeout=max(left, 0.0)) if left > 0 else self._q.get_nowait()
            except queue.Empty:
                msg = f"no matching sim event within {timeout} s (last: {self.events[-3:]})"
                raise TimeoutError(msg) from None
            self.events.append(event)
            if pred(event):
                return event

    def drain(self) -> list[dict[str, Any]]:
        """Every event received so far and not yet waited for (also kept in ``events``)."""
        out = []
        while True:
            try:
                out.append(self._q.get_nowait())
            except queue.Empty:
                break
        self.events.extend(out)
        return out

    def close(self) -> None:
        self._stop.set()
        self._reader.join(5)
        self._sock.close()


# --- command line ---------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m hil.ardusub_sim",
                                description=(__doc__ or "").splitlines()[0])  # fmt: skip
    add = p.add_argument
    add("--connection", default="udpout:127.0.0.1:14551",
        help="pymavlink connection string (default udpout:127.0.0.1:14551, the bridge's default "
        "udpin port)")  # fmt: skip
    add("--scenario", help="scenario name or .toml: initial state, current, vehicle")
    add("--vehicle", help="vehicle name or .toml (default: the scenario's, else bluerov2_heavy)")
    add("--voltage", type=float, default=16.0, help="T200 supply voltage, V (default 16)")
    add("--physics-rate", type=float, default=200.0, help="plant steps per s (default 200)")
    add("--plant-step", type=float, default=0.001, help="RK4 internal step, s (default 0.001)")
    add("--system-id", type=int, default=1, help="SYSID_THISMAV (default 1)")
    add("--gcs-sysid", type=int, default=255, help="SYSID_MYGCS (default 255)")
    add("--joystick-gain", type=float, default=1.0,
        help="joystick gain applied to MANUAL_CONTROL (default 1.0; ArduSub's JS_GAIN_DEFAULT is "
        "0.5 out of the box)")  # fmt: skip
    add("--fs-pilot-timeout", type=float, default=3.0,
        help="pilot-input failsafe: disarm after this long without input, s (0: off; default 3)")
    add("--initial-mode", type=int, default=MANUAL, help="custom_mode at boot (default 19 MANUAL)")
    add("--outputs", choices=[o.value for o in Outputs], default=Outputs.MIXER.value)
    add("--passthrough-channels", default="1,2,3,4,5,6,7,8",
        help="passthrough outputs: RC channel per motor, comma-separated")  # fmt: skip
    add("--attitude-rate", type=float, default=50.0, help="ATTITUDE_QUATERNION, Hz")
    add("--position-rate", type=float, default=50.0, help="LOCAL_POSITION_NED, Hz")
    add("--servo-rate", type=float, default=10.0, help="SERVO_OUTPUT_RAW, Hz")
    add("--monitor", metavar="HOST:PORT", help="send a JSON datagram per event here")
    add("--monitor-inputs", action="store_true",
        help="with --monitor: also an 'input' event for every pilot input taken")  # fmt: skip
    add("--summary", metavar="FILE.json", help="write counts and the final state at exit")
    add("-v", "--verbose", action="store_true")
    return p


def config_from_args(args: argparse.Namespace) -> SimConfig:
    sc = load_scenario(args.scenario) if args.scenario else None
    vehicle = load_vehicle(args.vehicle or (sc.vehicle if sc else "bluerov2_heavy"))
    if len(vehicle.thrusters) != 8:
        msg = f"--vehicle: expected the 8 thrusters of VECTORED_6DOF, got {len(vehicle.thrusters)}"
        raise ConfigError(msg)
    if not 0 < args.physics_rate <= 2000:
        msg = f"--physics-rate: expected 0 < rate <= 2000 Hz, got {args.physics_rate}"
        raise ConfigError(msg)
    try:
        channels = tuple(int(c) for c in args.passthrough_channels.split(","))
    except ValueError:
        msg = ("--passthrough-channels: expected comma-separated integers, got "
               f"{args.passthrough_channels!r}")
        raise ConfigError(msg) from None
    if len(channels) != 8 or not all(1 <= c <= RC_CHANNELS for c in channels):
        msg = f"--passthrough-channels: expected 8 channels in 1..{RC_CHANNELS}, got {channels}"
        raise ConfigError(msg)
    if not 0.1 <= args.joystick_gain <= 1.0:
        msg = f"--joystick-gain: expected 0.1..1.0, got {args.joystick_gain}"
        raise ConfigError(msg)
    return SimConfig(
        connection=args.connection, vehicle=vehicle, voltage=args.voltage,
        physics_rate_hz=args.physics_rate, plant_step=args.plant_step,
        current=sc.current if sc else np.zeros(3),
        eta0=sc.eta0 if sc else np.array([0.0, 0, 0, 1, 0, 0, 0]),
        nu0=sc.nu0 if sc else np.zeros(6), system_id=args.system_id, gcs_sysid=args.gcs_sysid,
        joystick_gain=args.joystick_gain, fs_pilot_timeout=args.fs_pilot_timeout,
        initial_mode=args.initial_mode, outputs=Outputs(args.outputs),
        passthrough_channels=channels, attitude_hz=args.attitude_rate,
        position_hz=args.position_rate, servo_hz=args.servo_rate,
        monitor_inputs=args.monitor_inputs,
    )  # fmt: skip


def _address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        msg = f"--monitor: expected HOST:PORT, got {text!r}"
        raise ConfigError(msg)
    return host, int(port)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging("ardusub-sim", args.verbose)
    try:
        cfg = config_from_args(args)
        monitor = _address(args.monitor) if args.monitor else None
        t200_curve(cfg.voltage)
    except (ConfigError, ValueError) as e:
        print(f"ardusub-sim: {e}", file=sys.stderr)
        return 2
    stop = stop_on_signals()
    sim = ArduSubSim(cfg, monitor=monitor)
    try:
        code = sim.run(stop)
    finally:
        if args.summary:
            Path(args.summary).write_text(json.dumps(sim.summary(), indent=2))
        sim.close()
    log.info("sim done: %d physics steps (%d late), %d pilot inputs, %d failsafes",
             sim.counts.physics_steps, sim.counts.late_steps, sim.counts.pilot_inputs,
             sim.counts.failsafes)  # fmt: skip
    return code


if __name__ == "__main__":
    sys.exit(main())
