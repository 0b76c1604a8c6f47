"""A simulated ArduSub vehicle on MAVLink (pymavlink over UDP): an alternative plant.

Run: ``python -m ardusub_sim --connection udpout:127.0.0.1:14551 --scenario pitch90``.

It speaks to a GCS as ArduSub does, as far as a MAVLink peer can tell, for the generation
chosen (``--generation``, :mod:`ardusub_sim.firmware`):

- HEARTBEAT at 1 Hz (MAV_TYPE_SUBMARINE, ARDUPILOTMEGA, SAFETY_ARMED when armed), each followed
  by NAMED_VALUE_FLOAT "PilotGain" (the joystick gain).
- COMMAND_LONG ARM_DISARM, DO_SET_MODE, SET_MESSAGE_INTERVAL, REQUEST_MESSAGE (AUTOPILOT_VERSION)
  and REQUEST_AUTOPILOT_CAPABILITIES, the SET_MODE message, each acknowledged; PARAM_REQUEST_LIST,
  PARAM_REQUEST_READ (by name or index) and PARAM_SET answered with PARAM_VALUE.
- Pilot input only from the GCS system id parameter (SYSID_MYGCS, or MAV_GCS_SYSID on 4.6):
  MANUAL_CONTROL through the joystick arithmetic (with s, t where the generation has them; the
  gain buttons ``--gain-buttons``), RC_CHANNELS_OVERRIDE directly. Overrides last
  RC_OVERRIDE_TIME; after that a channel falls back to the receiver (``--receiver``: sticks at
  their trims) or, with no receiver, keeps its last value, as RC_Channels does without new input.
- The RC channels are read at each physics step (the main loop), not per message: two messages
  that land in different steps are seen apart.
- MANUAL mode armed: channels -> inputs -> VECTORED_6DOF (MOT_n_DIRECTION inside) ->
  [linearisation, slew] -> PWM on the outputs whose SERVOn_FUNCTION is Motor1..8; an output with
  RCIN1..8 (51..58) passes its RC channel through, armed or not. Disarmed or another mode:
  motors at 1500 us.
- The pilot-input failsafe (FS_PILOT_INPUT 1 warn, 2 disarm): FS_PILOT_TIMEOUT s without pilot
  input -> STATUSTEXT "Lost manual control", neutral controls on channels 1..6, disarm on 2.
- Output n drives thruster n of the vehicle file; its thrust is ``propeller_n`` sense_n T200(PWM)
  along e_n (``--propellers``: the handedness of each propeller, by default what MOT_n_DIRECTION
  says: a vehicle whose set-up wizard got it right). The wrench B f is integrated by the
  project's plant model on the monotonic clock. Telemetry: ATTITUDE_QUATERNION,
  LOCAL_POSITION_NED (only with a position: ``--no-position`` is an EKF without one) and
  SERVO_OUTPUT_RAW.

Tests watch it through ``--monitor HOST:PORT`` (one JSON datagram per event with its monotonic
time) and ``--summary FILE.json`` (counts and the final state, written at exit).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import logging
import math
import queue
import select
import socket
import sys
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np

from ardusub_sim import firmware as fw
from interfaces.arrays import Vec, Vec6
from interfaces.errors import ConfigError
from physics.quaternion import rotation_matrix
from physics.scenario import load_scenario
from physics.t200 import T200Curve, t200_curve
from physics.vehicle import VehicleParams, load_vehicle
from plant_service.integrate import PeriodStepper
from runtime.cli import setup_logging, stop_on_signals
from runtime.clock import Clock, MonotonicClock

__all__ = [
    "ArduSubSim",
    "SimConfig",
    "SimMonitor",
    "free_udp_port",
    "main",
    "mavutil_v2",
    "motor_sense",
    "thruster_forces",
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
MAV_CMD_REQUEST_MESSAGE: Final = 512
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: Final = 520
MSG_ID_SET_MODE: Final = 11
MSG_ID_ATTITUDE_QUATERNION: Final = 31
MSG_ID_LOCAL_POSITION_NED: Final = 32
MSG_ID_SERVO_OUTPUT_RAW: Final = 36
MSG_ID_AUTOPILOT_VERSION: Final = 148
MAV_RESULT_ACCEPTED: Final = 0
MAV_RESULT_DENIED: Final = 2
MAV_RESULT_UNSUPPORTED: Final = 3
MAV_SEVERITY_CRITICAL: Final = 2
MAV_SEVERITY_INFO: Final = 6
MAV_PARAM_TYPE_REAL32: Final = 9
RC_IGNORE: Final = 65535
RC_CHANNELS: Final = 18
FS_PILOT_INPUT_DISARM: Final = 2


def mavutil_v2() -> Any:
    """pymavlink's mavutil with the MAVLink 2 ardupilotmega dialect (pymavlink reads MAVLINK20
    when the dialect is set)."""
    import os

    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    mavutil.set_dialect("ardupilotmega")
    return mavutil


@dataclass(frozen=True, slots=True)
class SimConfig:
    """The simulated vehicle.

    Attributes:
        connection: pymavlink connection string (``udpout:HOST:PORT`` to a GCS listening).
        vehicle: the plant and its thrusters (8, motor order).
        generation: the firmware generation.
        params: parameter overrides on top of ``firmware.default_params(generation)``.
        propellers: per thruster +1/-1, the propeller's handedness; None: MOT_n_DIRECTION.
        receiver: an RC receiver is connected (sticks at trim): expired overrides fall back.
        position: the EKF has a position (LOCAL_POSITION_NED is sent).
        gain_buttons: MANUAL_CONTROL button bits of k_gain_inc and k_gain_dec, or None.
        voltage: T200 supply voltage, V.
        physics_rate_hz: plant steps (and RC reads) per second; plant_step: RK4 step, s.
        current (3,), eta0 (7,), nu0 (6,): current NED m/s and initial state.
        initial_mode: custom_mode at boot (MANUAL, 19).
        attitude_hz, position_hz, servo_hz, heartbeat_hz: telemetry rates, Hz (0: off).
        monitor_inputs: also an "input" monitor event for every pilot input taken.
    """

    connection: str
    vehicle: VehicleParams
    generation: fw.Generation = fw.Generation.V4_6
    params: Mapping[str, float] = field(default_factory=dict)
    propellers: tuple[float, ...] | None = None
    receiver: bool = False
    position: bool = True
    gain_buttons: tuple[int, int] | None = None
    voltage: float = 16.0
    physics_rate_hz: float = 200.0
    plant_step: float = 0.001
    current: Vec = field(default_factory=lambda: np.zeros(3))
    eta0: Vec = field(default_factory=lambda: np.array([0.0, 0, 0, 1, 0, 0, 0]))
    nu0: Vec = field(default_factory=lambda: np.zeros(6))
    initial_mode: int = MANUAL
    attitude_hz: float = 50.0
    position_hz: float = 50.0
    servo_hz: float = 10.0
    heartbeat_hz: float = 1.0
    monitor_inputs: bool = False


# --- the thrusters (pure) -----------------------------------------------------------------------


def motor_sense(B: Vec) -> tuple[float, ...]:
    """Per motor, the sign of the force along e_i of a positive output with a standard propeller.

    ArduPilot's submarine model (SITL ``SIM_Submarine``) has a positive output of motor i push
    along body (forward_i, lateral_i, -throttle_i) of its VECTORED_6DOF factors: the sign of that
    direction against the thruster's own e_i (B's force rows) is the sense.
    """
    sense = []
    for i, f in enumerate(fw.VECTORED_6DOF):
        push = np.array([f[4], f[5], -f[3]])
        dot = float(push @ B[:3, i])
        if abs(dot) < 1e-6:
            msg = f"thruster {i + 1}: its direction is perpendicular to motor {i + 1}'s push"
            raise ConfigError(msg)
        sense.append(math.copysign(1.0, dot))
    return tuple(sense)


def thruster_forces(pwm: Sequence[float], curve: T200Curve, sense: Sequence[float],
                    propellers: Sequence[float]) -> Vec:  # fmt: skip
    """Force along each e_i, N: propeller_i sense_i T200(pwm_i)."""
    t = curve.pwm_to_force(np.asarray(pwm, dtype=np.float64))
    forces: Vec = np.asarray(sense) * np.asarray(propellers) * t
    return forces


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
    params_sent: int = 0
    failsafes: int = 0
    physics_steps: int = 0
    late_steps: int = 0
    sent: dict[str, int] = field(default_factory=dict)


class ArduSubSim:
    """The simulated vehicle: ``run(stop)`` serves MAVLink and steps the plant until ``stop``.

    ``handle(msg, now)`` takes one pymavlink message; ``step(now)`` reads the RC channels,
    computes the outputs, advances the plant one period and sends the telemetry due.
    Single-threaded.
    """

    def __init__(self, cfg: SimConfig, *, clock: Clock | None = None,
                 monitor: tuple[str, int] | None = None) -> None:  # fmt: skip
        self.cfg = cfg
        self.features = fw.FEATURES[cfg.generation]
        self.params: dict[str, float] = fw.default_params(cfg.generation)
        unknown = sorted(set(cfg.params) - set(self.params))
        if unknown:
            msg = f"params: not parameters of generation {cfg.generation.value}: {unknown}"
            raise ConfigError(msg)
        self.params.update(cfg.params)
        self._param_names = sorted(self.params)
        self.clock: Clock = clock or MonotonicClock()
        self._boot_ns = self.clock.now_ns()
        mavutil = mavutil_v2()
        self._conn = mavutil.mavlink_connection(
            cfg.connection, source_system=int(self.params["SYSID_THISMAV"]), source_component=1,
            dialect="ardupilotmega")  # fmt: skip
        self._mav = self._conn.mav
        self._fd: int | None = getattr(self._conn, "fd", None)
        self._B = cfg.vehicle.B_config
        if self._B.shape[1] != 8:
            msg = f"vehicle: expected the 8 thrusters of VECTORED_6DOF, got {self._B.shape[1]}"
            raise ConfigError(msg)
        self._sense = motor_sense(self._B)
        self._propellers = cfg.propellers or tuple(self._direction(i) for i in range(1, 9))
        self._curve = t200_curve(cfg.voltage)
        self._period_s = 1.0 / cfg.physics_rate_hz
        self._stepper = PeriodStepper(cfg.vehicle, cfg.current, self._period_s, h=cfg.plant_step)
        self._x: list[float] = [*cfg.eta0.tolist(), *cfg.nu0.tolist()]
        self._override = [0] * RC_CHANNELS  # 0: none
        self._override_ns = [0] * RC_CHANNELS
        self._radio_in = [float(self._trim(c)) for c in range(1, RC_CHANNELS + 1)]
        self._actuator = [0.0] * 8
        self._pwm = [1500] * 8
        self._tau = np.zeros(6)
        self.gain = fw.boot_gain(self.params)
        self._buttons_prev = 0
        self.armed = False
        self.mode = cfg.initial_mode
        self._last_pilot_ns: int | None = None
        self._fs_active = False
        self.counts = _Counts()
        self._intervals_ns = {
            MSG_ID_ATTITUDE_QUATERNION: _interval_ns(cfg.attitude_hz),
            MSG_ID_LOCAL_POSITION_NED: _interval_ns(cfg.position_hz) if cfg.position else 0,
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
            "SET_MODE": self._on_set_mode, "PARAM_REQUEST_LIST": self._on_param_list,
            "PARAM_REQUEST_READ": self._on_param_read, "PARAM_SET": self._on_param_set,
        }  # fmt: skip

    # --- parameters ---------------------------------------------------------------------------
    def _direction(self, i: int) -> float:
        return -1.0 if self.params[f"MOT_{i}_DIRECTION"] < 0 else 1.0

    def _trim(self, c: int) -> int:
        return int(self.params.get(f"RC{c}_TRIM", 1500))

    @property
    def gcs_sysid(self) -> int:
        return int(self.params[self.features.gcs_sysid_param])

    @property
    def system_id(self) -> int:
        return int(self.params["SYSID_THISMAV"])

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
        self._send(
            "COMMAND_ACK",
            lambda: self._mav.command_ack_send(
                command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            ),
        )

    # --- state changes ------------------------------------------------------------------------
    def _set_armed(self, armed: bool, now: int, why: str) -> None:
        if armed == self.armed:
            return
        self.armed = armed
        self._event("armed" if armed else "disarmed", now, reason=why)
        self._text(MAV_SEVERITY_INFO, f"{'Arming' if armed else 'Disarming'} motors ({why})")
        log.info("%s (%s)", "armed" if armed else "disarmed", why)

    def _read_rc(self, now: int) -> None:
        """RC_Channels::read_input: overrides while fresh, else the receiver, else unchanged."""
        timeout = int(self.params["RC_OVERRIDE_TIME"] * 1e9)
        for i in range(RC_CHANNELS):
            if self._override[i] and (timeout < 0 or now - self._override_ns[i] <= timeout):
                self._radio_in[i] = float(self._override[i])
            elif self.cfg.receiver:
                self._radio_in[i] = float(self._trim(i + 1))

    def _update_outputs(self, now: int) -> None:
        """Outputs 1..8 from the channels (one motor loop of ``_period_s``)."""
        p, f = self.params, self.features
        motors: list[float] | None = None
        if self.armed and self.mode == MANUAL:
            inputs = fw.manual_mode_inputs(self._radio_in[:6], p, f)
            motors = list(fw.vectored_6dof(inputs, [self._direction(i) for i in range(1, 9)]))
        pwm_min, pwm_max = int(p["MOT_PWM_MIN"]), int(p["MOT_PWM_MAX"])
        pwm = []
        for n in range(1, 9):
            function = int(p.get(f"SERVO{n}_FUNCTION", 0))
            if fw.SERVO_RCIN1 <= function < fw.SERVO_RCIN1 + 16:  # passthrough, armed or not
                pwm.append(int(self._radio_in[function - fw.SERVO_RCIN1]))
                continue
            k = function - fw.SERVO_MOTOR1
            if not 0 <= k < 8:
                pwm.append(1500)
                continue
            thrust = motors[k] if motors is not None else 0.0
            if f.thrust_linearisation:
                act = math.copysign(fw.thrust_to_actuator(abs(thrust), p["MOT_THST_EXPO"],
                                                          p["MOT_SPIN_MIN"], p["MOT_SPIN_MAX"]),
                                    thrust) if thrust else 0.0  # fmt: skip
                act = fw.slew(self._actuator[k], act, self._period_s, p["MOT_SLEW_UP_TIME"],
                              p["MOT_SLEW_DN_TIME"])  # fmt: skip
            else:
                act = thrust
            self._actuator[k] = act
            pwm.append(fw.motor_pwm(act, pwm_min, pwm_max, f) if motors is not None else 1500)
        if pwm != self._pwm:
            self._pwm = pwm
            forces = thruster_forces(pwm, self._curve, self._sense, self._propellers)
            self._tau = self._B @ forces
            self._event("outputs", now, pwm=pwm, neutral=all(v == 1500 for v in pwm))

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

    # --- MAVLink in ---------------------------------------------------------------------------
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

    def _set_override(self, c: int, v: int, now: int) -> None:
        self._override[c - 1], self._override_ns[c - 1] = v, now

    def _on_manual_control(self, m: Any, now: int) -> None:
        if m.get_srcSystem() != self.gcs_sysid:
            self._ignored("MANUAL_CONTROL", m, now)
            return
        if m.target != self.system_id:
            return
        self._buttons(int(m.buttons), now)
        ext = int(getattr(m, "enabled_extensions", 0) or 0)
        channels = fw.manual_control_channels(
            m.x, m.y, m.z, m.r, gain=self.gain, thr_gain=self.params["JS_THR_GAIN"],
            features=self.features, s=int(getattr(m, "s", 0) or 0),
            t=int(getattr(m, "t", 0) or 0), extensions=ext)  # fmt: skip
        for c, v in enumerate(channels, start=1):
            self._set_override(c, v, now)
        self.counts.actuator_messages += 1
        self._pilot_input(now, "MANUAL_CONTROL")

    def _buttons(self, buttons: int, now: int) -> None:
        if self.cfg.gain_buttons is not None:
            for bit, up in zip(self.cfg.gain_buttons, (True, False), strict=True):
                if buttons & (1 << bit) and not self._buttons_prev & (1 << bit):
                    self.gain = fw.gain_step(self.gain, self.params, up)
                    self._text(MAV_SEVERITY_INFO, f"#Gain is {self.gain * 100:2.0f}%")
                    self._event("gain", now, gain=self.gain)
        self._buttons_prev = buttons

    def _on_rc_override(self, m: Any, now: int) -> None:
        if m.get_srcSystem() != self.gcs_sysid:
            self._ignored("RC_CHANNELS_OVERRIDE", m, now)
            return
        if m.target_system not in (0, self.system_id):
            return
        for c in range(1, RC_CHANNELS + 1):
            v = int(getattr(m, f"chan{c}_raw"))
            if v == RC_IGNORE or (c > 8 and v == 0):
                continue
            if c > 8 and v == RC_IGNORE - 1:
                v = 0  # "release" for channels 9..18
            self._set_override(c, v, now)
        self.counts.actuator_messages += 1
        if self.features.rc_override_is_pilot_input:
            self._pilot_input(now, "RC_CHANNELS_OVERRIDE")

    def _on_command_long(self, m: Any, now: int) -> None:
        if m.target_system not in (0, self.system_id):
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
            if msg_id not in self._intervals_ns or (msg_id == MSG_ID_LOCAL_POSITION_NED
                                                    and not self.cfg.position):  # fmt: skip
                self._ack(cmd, MAV_RESULT_UNSUPPORTED if msg_id not in self._intervals_ns
                          else MAV_RESULT_DENIED, m)  # fmt: skip
                return
            if interval_us < 0:
                self._intervals_ns[msg_id] = 0
            elif interval_us == 0:
                self._intervals_ns[msg_id] = self._defaults[msg_id]
            else:
                self._intervals_ns[msg_id] = int(interval_us * 1000)
            self._next_ns[msg_id] = now
            self._ack(cmd, MAV_RESULT_ACCEPTED, m)
        elif ((cmd == MAV_CMD_REQUEST_MESSAGE and int(m.param1) == MSG_ID_AUTOPILOT_VERSION)
              or cmd == MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):  # fmt: skip
            self._ack(cmd, MAV_RESULT_ACCEPTED, m)
            self._autopilot_version()
        else:
            self._ack(cmd, MAV_RESULT_UNSUPPORTED, m)

    def _autopilot_version(self) -> None:
        capabilities = 0xFFFF  # what ArduSub claims does not matter to a bridge
        self._send(
            "AUTOPILOT_VERSION",
            lambda: self._mav.autopilot_version_send(
                capabilities,
                fw.flight_sw_version(self.cfg.generation),
                0,
                0,
                0,
                b"\0" * 8,
                b"\0" * 8,
                b"\0" * 8,
                0,
                0,
                0,
            ),
        )

    def _on_set_mode(self, m: Any, now: int) -> None:
        if m.target_system != self.system_id:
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
            if mode == MANUAL:
                self._neutral_controls(now)  # ModeManual::init
        return MAV_RESULT_ACCEPTED

    def _param_value(self, name: str) -> None:
        i = self._param_names.index(name)
        self.counts.params_sent += 1
        self._send(
            "PARAM_VALUE",
            lambda: self._mav.param_value_send(
                name.encode(),
                float(self.params[name]),
                MAV_PARAM_TYPE_REAL32,
                len(self._param_names),
                i,
            ),
        )

    def _on_param_list(self, m: Any, now: int) -> None:
        if m.target_system not in (0, self.system_id):
            return
        for name in self._param_names:
            self._param_value(name)

    def _on_param_read(self, m: Any, now: int) -> None:
        if m.target_system not in (0, self.system_id):
            return
        index = int(m.param_index)
        name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
        name = name.rstrip("\0")
        if index >= 0:
            if index < len(self._param_names):
                self._param_value(self._param_names[index])
        elif name in self.params:
            self._param_value(name)

    def _on_param_set(self, m: Any, now: int) -> None:
        if m.target_system not in (0, self.system_id):
            return
        name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
        name = name.rstrip("\0")
        if name in self.params and math.isfinite(m.param_value):
            self.params[name] = float(m.param_value)
            self._param_value(name)

    # --- time steps ---------------------------------------------------------------------------
    def step(self, now: int) -> None:
        """The period ending at ``now``: integrate it with the wrench of its start, then the
        failsafe, the RC read and the outputs for the next period, then the telemetry due."""
        self._x = self._stepper.advance(self._x, tuple(self._tau.tolist()))
        self.counts.physics_steps += 1
        self._failsafe(now)
        self._read_rc(now)
        self._update_outputs(now)
        self._telemetry(now)

    def _neutral_controls(self, now: int) -> None:
        """``Sub::set_neutral_controls``: channels 1..6 overridden to 1500 (older) or put at
        their trims."""
        for c in range(1, 7):
            v = self._trim(c) if self.features.neutral_at_trim else 1500
            self._radio_in[c - 1] = float(v)
            self._override[c - 1] = 0 if self.features.neutral_at_trim else v
            self._override_ns[c - 1] = now

    def _failsafe(self, now: int) -> None:
        action = int(self.params["FS_PILOT_INPUT"])
        if action == 0 or self._fs_active:
            return
        last = self._last_pilot_ns if self._last_pilot_ns is not None else self._boot_ns
        if now - last < int(self.params["FS_PILOT_TIMEOUT"] * 1e9):
            return
        if not self.armed and self._last_pilot_ns is None:
            return  # nothing to protect yet; ArduSub would flag it, harmlessly
        self._fs_active = True
        self.counts.failsafes += 1
        self._text(MAV_SEVERITY_CRITICAL, "Lost manual control")
        log.warning("pilot-input failsafe: no input for %.1f s", (now - last) / 1e9)
        self._event("failsafe", now)
        self._neutral_controls(now)
        self._update_outputs(now)  # the motors see the neutral controls before the disarm
        if action == FS_PILOT_INPUT_DISARM:
            self._set_armed(False, now, "failsafe")

    def _telemetry(self, now: int) -> None:
        boot_ms = (now - self._boot_ns) // 1_000_000
        x = self._x
        if now >= self._next_hb:
            self._heartbeat(boot_ms)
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
                self._send(
                    "LOCAL_POSITION_NED",
                    functools.partial(
                        self._mav.local_position_ned_send, boot_ms, x[0], x[1], x[2], *v_n
                    ),
                )
            else:
                pwm = self._pwm + [0] * 8
                self._send(
                    "SERVO_OUTPUT_RAW",
                    functools.partial(
                        self._mav.servo_output_raw_send, (boot_ms * 1000) & 0xFFFFFFFF, 0, *pwm[:16]
                    ),
                )

    def _heartbeat(self, boot_ms: int) -> None:
        base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
        base |= MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.armed:
            base |= MAV_MODE_FLAG_SAFETY_ARMED
        status = MAV_STATE_CRITICAL if self._fs_active else (
            MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY)  # fmt: skip
        self._send(
            "HEARTBEAT",
            lambda: self._mav.heartbeat_send(
                MAV_TYPE_SUBMARINE, MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode, status
            ),
        )
        self._send(
            "NAMED_VALUE_FLOAT",
            lambda: self._mav.named_value_float_send(
                boot_ms & 0xFFFFFFFF, b"PilotGain", float(self.gain)
            ),
        )

    # --- the loop -----------------------------------------------------------------------------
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
        log.info("ArduSub %s sim up: system %d, mode %d, physics %g Hz on %s",
                 self.cfg.generation.value, self.system_id, self.mode, self.cfg.physics_rate_hz,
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
            "generation": self.cfg.generation.value, "received": c.received,
            "mavlink1_frames": c.mavlink1_frames, "pilot_inputs": c.pilot_inputs,
            "actuator_messages": c.actuator_messages, "ignored_inputs": c.ignored_inputs,
            "gcs_heartbeats": c.gcs_heartbeats, "gcs_types": sorted(c.gcs_types),
            "commands": c.commands, "params_sent": c.params_sent, "failsafes": c.failsafes,
            "physics_steps": c.physics_steps, "late_steps": c.late_steps, "sent": c.sent,
            "armed": self.armed, "mode": self.mode, "gain": self.gain, "pwm": self._pwm,
            "state": list(self._x),
        }  # fmt: skip

    def close(self) -> None:
        self._conn.close()
        if self._mon_sock is not None:
            self._mon_sock.close()


def _interval_ns(rate_hz: float) -> int:
    return round(1e9 / rate_hz) if rate_hz > 0 else 0


# --- the monitor's receiving end (tests) --------------------------------------------------------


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
                event = self._q.get(timeout=left) if left > 0 else self._q.get_nowait()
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


# --- command line -------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m ardusub_sim",
                                description=(__doc__ or "").splitlines()[0])  # fmt: skip
    add = p.add_argument
    add("--connection", default="udpout:127.0.0.1:14551",
        help="pymavlink connection string (default udpout:127.0.0.1:14551, the bridge's default "
        "udpin port)")  # fmt: skip
    add("--generation", choices=[g.value for g in fw.Generation], default=fw.Generation.V4_6.value,
        help="firmware generation (default 4.6)")  # fmt: skip
    add(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set a parameter (repeatable), e.g. --param MOT_3_DIRECTION=-1",
    )
    add("--propellers", help="per thruster +1/-1 (comma-separated): propeller handedness "
        "(default: as MOT_n_DIRECTION says)")  # fmt: skip
    add("--receiver", action="store_true", help="an RC receiver is connected (sticks at trim)")
    add("--no-position", action="store_true", help="no EKF position: no LOCAL_POSITION_NED")
    add("--gain-buttons", metavar="INC,DEC", help="button bits of gain up and gain down")
    add("--scenario", help="scenario name or .toml: initial state, current, vehicle")
    add("--vehicle", help="vehicle name or .toml (default: the scenario's, else bluerov2_heavy)")
    add("--voltage", type=float, default=16.0, help="T200 supply voltage, V (default 16)")
    add("--physics-rate", type=float, default=200.0, help="plant steps per s (default 200)")
    add("--plant-step", type=float, default=0.001, help="RK4 internal step, s (default 0.001)")
    add("--system-id", type=int, default=1, help="SYSID_THISMAV (default 1)")
    add("--gcs-sysid", type=int, default=255, help="the GCS system id parameter (default 255)")
    add("--joystick-gain", type=float, default=1.0,
        help="JS_GAIN_DEFAULT (default 1.0 here; ArduSub ships 0.5)")  # fmt: skip
    add("--fs-pilot-timeout", type=float, default=3.0, help="FS_PILOT_TIMEOUT, s (default 3)")
    add("--initial-mode", type=int, default=MANUAL, help="custom_mode at boot (default 19 MANUAL)")
    add("--attitude-rate", type=float, default=50.0, help="ATTITUDE_QUATERNION, Hz")
    add("--position-rate", type=float, default=50.0, help="LOCAL_POSITION_NED, Hz")
    add("--servo-rate", type=float, default=10.0, help="SERVO_OUTPUT_RAW, Hz")
    add("--monitor", metavar="HOST:PORT", help="send a JSON datagram per event here")
    add("--monitor-inputs", action="store_true",
        help="with --monitor: also an 'input' event for every pilot input taken")  # fmt: skip
    add("--summary", metavar="FILE.json", help="write counts and the final state at exit")
    add("-v", "--verbose", action="store_true")
    return p


def _signs(text: str, what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 8 or any(v not in (-1.0, 1.0) for v in values):
        msg = f"{what}: expected 8 comma-separated values of +1 or -1, got {text!r}"
        raise ConfigError(msg)
    return values


def config_from_args(args: argparse.Namespace) -> SimConfig:
    sc = load_scenario(args.scenario) if args.scenario else None
    vehicle = load_vehicle(args.vehicle or (sc.vehicle if sc else "bluerov2_heavy"))
    if len(vehicle.thrusters) != 8:
        msg = f"--vehicle: expected the 8 thrusters of VECTORED_6DOF, got {len(vehicle.thrusters)}"
        raise ConfigError(msg)
    if not 0 < args.physics_rate <= 2000:
        msg = f"--physics-rate: expected 0 < rate <= 2000 Hz, got {args.physics_rate}"
        raise ConfigError(msg)
    if not 0.1 <= args.joystick_gain <= 1.0:
        msg = f"--joystick-gain: expected 0.1..1.0, got {args.joystick_gain}"
        raise ConfigError(msg)
    gen = fw.Generation(args.generation)
    params: dict[str, float] = {
        "JS_GAIN_DEFAULT": args.joystick_gain, "JS_GAIN_MAX": max(1.0, args.joystick_gain),
        "FS_PILOT_TIMEOUT": args.fs_pilot_timeout, "SYSID_THISMAV": float(args.system_id),
        fw.FEATURES[gen].gcs_sysid_param: float(args.gcs_sysid)}  # fmt: skip
    for item in args.param:
        name, sep, value = item.partition("=")
        try:
            params[name] = float(value)
        except ValueError:
            sep = ""
        if not sep or not math.isfinite(params.get(name, math.nan)):
            msg = f"--param: expected NAME=VALUE with a finite number, got {item!r}"
            raise ConfigError(msg)
    buttons = None
    if args.gain_buttons:
        try:
            inc, dec = (int(b) for b in args.gain_buttons.split(","))
        except ValueError:
            msg = f"--gain-buttons: expected INC,DEC button bits, got {args.gain_buttons!r}"
            raise ConfigError(msg) from None
        buttons = (inc, dec)
    return SimConfig(
        connection=args.connection, vehicle=vehicle, generation=gen, params=params,
        propellers=_signs(args.propellers, "--propellers") if args.propellers else None,
        receiver=args.receiver, position=not args.no_position, gain_buttons=buttons,
        voltage=args.voltage, physics_rate_hz=args.physics_rate, plant_step=args.plant_step,
        current=sc.current if sc else np.zeros(3),
        eta0=sc.eta0 if sc else np.array([0.0, 0, 0, 1, 0, 0, 0]),
        nu0=sc.nu0 if sc else np.zeros(6), initial_mode=args.initial_mode,
        attitude_hz=args.attitude_rate, position_hz=args.position_rate, servo_hz=args.servo_rate,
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
        sim = ArduSubSim(cfg, monitor=monitor)
    except (ConfigError, ValueError) as e:
        print(f"ardusub-sim: {e}", file=sys.stderr)
        return 2
    stop = stop_on_signals()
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


def thruster_wrench(pwm: Sequence[float], curve: T200Curve, sense: Sequence[float],
                    propellers: Sequence[float], B: Vec) -> Vec6:  # fmt: skip
    """Body wrench (6,), N and N m, of the outputs' PWM: B @ forces."""
    tau: Vec6 = B @ thruster_forces(pwm, curve, sense, propellers)
    return tau
