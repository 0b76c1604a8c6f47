"""mavlink-bridge configuration: a TOML file (``bridge/configs/*.toml``), validated once.

Layout (every key optional except where noted; defaults are the BlueROV2 Heavy on ArduSub):

    vehicle = "bluerov2_heavy"   # vehicle file: built-in name or path (relative to this file)
    [mavlink]    connection, baud, system_id, component_id, target_system, target_component,
                 heartbeat_rate_hz, heartbeat_timeout, connect_timeout, command_timeout,
                 command_retries, flight_mode, set_mode
    [output]     mode ("pilot" | "thrusters"), rate_hz, wrench_timeout, voltage
    [output.pilot]      transport ("manual_control" | "rc_override"), joystick_gain
    [output.thrusters]  channels, sense ("ardusub" | list of +-1), pwm_min, pwm_max
    [telemetry]  state_rate_hz, request_rate_hz, position_source, odometry_timeout
    [status]     rate_hz

Unknown keys are errors (a typo in a safety setting must not pass silently). Every error is a
:class:`interfaces.errors.ConfigError` naming the file, the table and the field, with what was
expected and what was given; a value given on the command line is named by its flag instead.
"""

from __future__ import annotations

import importlib.util
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from importlib import resources
from pathlib import Path
from typing import Any

from bridge.ardusub import Mixer
from interfaces.errors import ConfigError
from interfaces.keys import Keys
from physics.t200 import t200_curve
from physics.vehicle import BUILTIN_VEHICLES, VehicleParams, load_vehicle, vehicle_path

__all__ = [
    "ARDUSUB_MANUAL",
    "BridgeConfig",
    "MavlinkSettings",
    "OutputMode",
    "OutputSettings",
    "PilotSettings",
    "PilotTransport",
    "PositionSource",
    "TelemetrySettings",
    "ThrusterSettings",
    "bridge_config_path",
    "builtin_bridge_configs",
    "config_from_dict",
    "load_bridge_config",
]

ARDUSUB_MANUAL = 19
"""ArduSub's MANUAL flight mode (heartbeat custom_mode): a pure mixer of the six pilot inputs."""

_UDP_TCP_PREFIXES = ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin")
_RC_CHANNELS = 18
"""RC_CHANNELS_OVERRIDE carries channels 1..18 (MAVLink 2)."""


class OutputMode(StrEnum):
    """How a wrench reaches the thrusters."""

    PILOT = "pilot"
    """ArduSub in MANUAL mode is the mixer: the bridge sends the six pilot inputs that make it
    produce the allocated thrusts (inverse of VECTORED_6DOF and the T200 curve)."""
    THRUSTERS = "thrusters"
    """Per-thruster PWM on RC override channels, which the autopilot passes to the motor outputs
    (SERVOn_FUNCTION = RCINx)."""


class PilotTransport(StrEnum):
    """Which MAVLink messages carry the pilot inputs in ``pilot`` mode."""

    MANUAL_CONTROL = "manual_control"
    """MANUAL_CONTROL x, y, z, r (forward, lateral, throttle, yaw; scaled by ArduSub's joystick
    gain) followed by RC_CHANNELS_OVERRIDE of channels 1 and 2 (pitch, roll)."""
    RC_OVERRIDE = "rc_override"
    """RC_CHANNELS_OVERRIDE of channels 1..6 only (no joystick gain, no joystick processing)."""


class PositionSource(StrEnum):
    """Where position and velocity come from (attitude is always ATTITUDE_QUATERNION)."""

    AUTO = "auto"
    """ODOMETRY while it arrives (within ``odometry_timeout``), else LOCAL_POSITION_NED."""
    LOCAL_POSITION_NED = "local_position_ned"
    ODOMETRY = "odometry"


@dataclass(frozen=True, slots=True)
class MavlinkSettings:
    """The MAVLink link and the autopilot set-up.

    Attributes:
        connection: a pymavlink connection string: ``udpin:0.0.0.0:14551``,
            ``udpout:192.168.2.2:14551``, ``tcp:192.168.2.2:5760`` or a serial device.
        baud: serial baud rate (serial connections only).
        system_id: our system id; ArduSub takes overrides only from ``SYSID_MYGCS`` (255).
        component_id: our component id (190, MAV_COMP_ID_MISSIONPLANNER, like a GCS).
        target_system: the vehicle's system id; 0 takes the first autopilot heard.
        target_component: the autopilot's component id (1).
        heartbeat_rate_hz: our GCS heartbeat rate, Hz.
        heartbeat_timeout: the link counts as lost after this long without a vehicle heartbeat, s.
        connect_timeout: how long to wait for the vehicle's first heartbeat, s (0: forever).
        command_timeout: how long to wait for each COMMAND_ACK, s.
        command_retries: attempts per command.
        flight_mode: ArduSub custom_mode to set and verify (19 MANUAL).
        set_mode: set ``flight_mode`` at start and go neutral whenever the vehicle leaves it
            (the pilot inputs mean thrust only in MANUAL); false: leave the mode alone.
        preflight: read AUTOPILOT_VERSION and the parameters the mapping depends on before
            anything else, build the mapping from them and refuse a vehicle the model cannot
            represent (``bridge.vehicle_setup``); false: assume the README's set-up.
    """

    connection: str = "udpin:0.0.0.0:14551"
    baud: int = 115200
    system_id: int = 255
    component_id: int = 190
    target_system: int = 0
    target_component: int = 1
    heartbeat_rate_hz: float = 1.0
    heartbeat_timeout: float = 3.0
    connect_timeout: float = 30.0
    command_timeout: float = 1.0
    command_retries: int = 3
    flight_mode: int = ARDUSUB_MANUAL
    set_mode: bool = True
    preflight: bool = True


@dataclass(frozen=True, slots=True)
class PilotSettings:
    """``pilot`` mode.

    Attributes:
        transport: the messages that carry the inputs (see :class:`PilotTransport`).
        joystick_gain: ArduSub's current joystick gain (JS_GAIN_DEFAULT, 0.5 out of the box):
            MANUAL_CONTROL x, y, z, r are divided by it so the vehicle sees the intended inputs.
            Inputs above the gain cannot be sent: set the vehicle's gain to 1.0.
    """

    transport: PilotTransport = PilotTransport.MANUAL_CONTROL
    joystick_gain: float = 1.0


@dataclass(frozen=True, slots=True)
class ThrusterSettings:
    """``thrusters`` mode.

    Attributes:
        channels: RC override channel (1..18) of each thruster, vehicle-file order.
        sense: per thruster +1 or -1, the sign of the force along e_i for PWM above 1500 us;
            None: the sense ArduSub's VECTORED_6DOF frame implies for this geometry (the stock
            BlueROV2 Heavy wiring: -1 on all eight).
        pwm_min, pwm_max: the PWM range sent, us (1100 <= pwm_min < 1500 < pwm_max <= 1900).
    """

    channels: tuple[int, ...] = (1, 2, 3, 4, 5, 6, 7, 8)
    sense: tuple[float, ...] | None = None
    pwm_min: int = 1100
    pwm_max: int = 1900


@dataclass(frozen=True, slots=True)
class OutputSettings:
    """What goes to the autopilot.

    Attributes:
        mode: pilot or thrusters.
        rate_hz: the command stream's rate, Hz; the last command (or neutral) is re-sent at this
            rate even when tau is zero, so the pilot-input failsafe stays quiet.
        wrench_timeout: no wrench for this long -> neutral outputs, s.
        voltage: the thrusters' supply voltage, V (T200 curve, 10-20 V).
        pilot, thrusters: the settings of each mode.
    """

    mode: OutputMode = OutputMode.PILOT
    rate_hz: float = 50.0
    wrench_timeout: float = 0.25
    voltage: float = 16.0
    pilot: PilotSettings = field(default_factory=PilotSettings)
    thrusters: ThrusterSettings = field(default_factory=ThrusterSettings)


@dataclass(frozen=True, slots=True)
class TelemetrySettings:
    """Telemetry -> ``{ns}/state``.

    Attributes:
        state_rate_hz: states are published as attitude arrives, at most this often, Hz.
        request_rate_hz: rate asked of ATTITUDE_QUATERNION and LOCAL_POSITION_NED (and ODOMETRY
            when it is the source) with MAV_CMD_SET_MESSAGE_INTERVAL, Hz; 0: ask nothing.
        position_source: see :class:`PositionSource`.
        odometry_timeout: ``auto`` falls back to LOCAL_POSITION_NED after this long without
            ODOMETRY, s.
    """

    state_rate_hz: float = 50.0
    request_rate_hz: float = 50.0
    position_source: PositionSource = PositionSource.AUTO
    odometry_timeout: float = 1.0


@dataclass(frozen=True, slots=True)
class BridgeConfig:
    """Everything mavlink-bridge needs.

    Attributes:
        vehicle: the vehicle (thruster geometry) the wrench is allocated over.
        mavlink, output, telemetry: the sections above.
        status_rate_hz: ``{ns}/bridge/status`` rate, Hz (and at once on every change).
        keys: key expressions of the vehicle's namespace.
        dry_run: compute and publish everything, send no actuator message (and neither set the
            mode nor arm).
        arm: arm at start (COMMAND_ACK and heartbeat checked) and disarm at exit.
        path: the file it came from ("" when built in code).
    """

    vehicle: VehicleParams
    mavlink: MavlinkSettings = field(default_factory=MavlinkSettings)
    output: OutputSettings = field(default_factory=OutputSettings)
    telemetry: TelemetrySettings = field(default_factory=TelemetrySettings)
    status_rate_hz: float = 1.0
    keys: Keys = field(default_factory=Keys)
    dry_run: bool = False
    arm: bool = False
    path: str = ""

    @property
    def n_thrusters(self) -> int:
        return len(self.vehicle.thrusters)


# --- loading ---------------------------------------------------------------------------------


def builtin_bridge_configs() -> list[str]:
    """Names of the configs shipped in ``bridge/configs``."""
    folder = resources.files("bridge") / "configs"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def bridge_config_path(name_or_path: str | Path) -> Path:
    """Resolve a built-in config name (``bluerov2_heavy``) or a path."""
    s = str(name_or_path)
    if not s.endswith(".toml") and s in builtin_bridge_configs():
        return Path(str(resources.files("bridge") / "configs" / f"{s}.toml"))
    return Path(s)


def load_bridge_config(
    name_or_path: str | Path = "bluerov2_heavy",
    *,
    overrides: Mapping[str, tuple[object, str]] | None = None,
    keys: Keys | None = None,
    dry_run: bool = False,
    arm: bool = False,
) -> BridgeConfig:
    """Load and validate a bridge config; ``overrides`` replace file values before validation.

    Args:
        name_or_path: built-in name or path of the TOML file.
        overrides: ``{"output.rate_hz": (50.0, "--rate"), ...}``: dotted field -> (value, the
            flag it came from, which errors then name).
        keys, dry_run, arm: taken as given.

    Raises:
        ConfigError: naming the file (or flag), table and field.
    """
    p = bridge_config_path(name_or_path)
    try:
        with p.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        msg = (f"{p}: bridge config file not found (built-in configs: "
               f"{', '.join(builtin_bridge_configs())})")  # fmt: skip
        raise ConfigError(msg) from None
    except tomllib.TOMLDecodeError as e:
        msg = f"{p}: not valid TOML: {e}"
        raise ConfigError(msg) from None
    return config_from_dict(data, path=str(p), overrides=overrides, keys=keys, dry_run=dry_run,
                            arm=arm)  # fmt: skip


def config_from_dict(
    data: Mapping[str, Any],
    *,
    path: str = "<dict>",
    overrides: Mapping[str, tuple[object, str]] | None = None,
    keys: Keys | None = None,
    dry_run: bool = False,
    arm: bool = False,
) -> BridgeConfig:
    """Build a BridgeConfig from the TOML layout (module docstring); see ``load_bridge_config``."""
    if not isinstance(data, Mapping):
        msg = f"{path}: expected a table at the top level, got {type(data).__name__}"
        raise ConfigError(msg)
    flags: dict[str, str] = {}
    merged = _deep_copy(data)
    for dotted, (value, flag) in (overrides or {}).items():
        *tables, key = dotted.split(".")
        node = merged
        for t in tables:
            sub = node.setdefault(t, {})
            if not isinstance(sub, dict):
                break  # the table itself is malformed: the reader reports it
            node = sub
        else:
            node[key] = value
        flags[dotted] = flag
    r = _Reader(merged, path, "", flags)
    r.only({"vehicle", "mavlink", "output", "telemetry", "status"})
    vehicle = _vehicle(r, path)

    m = r.table("mavlink")
    m.only(set(MavlinkSettings.__dataclass_fields__))
    mav = MavlinkSettings(
        connection=_connection(m),
        baud=m.integer("baud", 115200, lo=1),
        system_id=m.integer("system_id", 255, lo=1, hi=255),
        component_id=m.integer("component_id", 190, lo=0, hi=255),
        target_system=m.integer("target_system", 0, lo=0, hi=255),
        target_component=m.integer("target_component", 1, lo=0, hi=255),
        heartbeat_rate_hz=m.number("heartbeat_rate_hz", 1.0, lo=0.2, hi=10.0),
        heartbeat_timeout=m.number("heartbeat_timeout", 3.0, lo=0.5, hi=60.0),
        connect_timeout=m.number("connect_timeout", 30.0, lo=0.0, hi=3600.0),
        command_timeout=m.number("command_timeout", 1.0, lo=0.05, hi=30.0),
        command_retries=m.integer("command_retries", 3, lo=1, hi=20),
        flight_mode=m.integer("flight_mode", ARDUSUB_MANUAL, lo=0, hi=2**32 - 1),
        set_mode=m.boolean("set_mode", True),
        preflight=m.boolean("preflight", True),
    )

    o = r.table("output")
    o.only({"mode", "rate_hz", "wrench_timeout", "voltage", "pilot", "thrusters"})
    mode = o.choice("mode", OutputMode, OutputMode.PILOT)
    voltage = o.number("voltage", 16.0, lo=10.0, hi=20.0)
    op = o.table("pilot")
    op.only({"transport", "joystick_gain"})
    pilot = PilotSettings(
        transport=op.choice("transport", PilotTransport, PilotTransport.MANUAL_CONTROL),
        joystick_gain=op.number("joystick_gain", 1.0, lo=0.1, hi=1.0),
    )
    thrusters = _thruster_settings(o.table("thrusters"), vehicle, mode)
    output = OutputSettings(
        mode=mode,
        rate_hz=o.number("rate_hz", 50.0, lo=1.0, hi=400.0),
        wrench_timeout=o.number("wrench_timeout", 0.25, lo=0.01, hi=5.0),
        voltage=voltage, pilot=pilot, thrusters=thrusters,
    )  # fmt: skip
    if mode is OutputMode.PILOT:
        _check_pilot_geometry(vehicle, o)
    t200_curve(voltage)  # range checked above; builds once here so a bad table fails at load

    tm = r.table("telemetry")
    tm.only(set(TelemetrySettings.__dataclass_fields__))
    telemetry = TelemetrySettings(
        state_rate_hz=tm.number("state_rate_hz", 50.0, lo=1.0, hi=400.0),
        request_rate_hz=tm.number("request_rate_hz", 50.0, lo=0.0, hi=400.0),
        position_source=tm.choice("position_source", PositionSource, PositionSource.AUTO),
        odometry_timeout=tm.number("odometry_timeout", 1.0, lo=0.05, hi=60.0),
    )
    s = r.table("status")
    s.only({"rate_hz"})
    status_rate = s.number("rate_hz", 1.0, lo=0.1, hi=100.0)
    return BridgeConfig(vehicle=vehicle, mavlink=mav, output=output, telemetry=telemetry,
                        status_rate_hz=status_rate, keys=keys or Keys(), dry_run=dry_run,
                        arm=arm, path=path)  # fmt: skip


# --- helpers ---------------------------------------------------------------------------------


def _deep_copy(d: Mapping[str, Any]) -> dict[str, Any]:
    return {k: _deep_copy(v) if isinstance(v, Mapping) else v for k, v in d.items()}


def _vehicle(r: _Reader, path: str) -> VehicleParams:
    name = r.get("vehicle", "bluerov2_heavy")
    if not isinstance(name, str) or not name:
        raise r.error("vehicle", "a built-in vehicle name or a path to a vehicle .toml", name)
    if name in BUILTIN_VEHICLES:
        where: str | Path = name
    else:
        p = vehicle_path(name)
        if not p.is_absolute() and path not in ("<dict>", ""):
            p = Path(path).parent / p
        where = p
    try:
        vehicle = load_vehicle(where)
    except ConfigError as err:
        msg = f"{r.name('vehicle')}: {err}"
        raise ConfigError(msg) from None
    if not vehicle.thrusters:
        raise r.error("vehicle", "a vehicle file with a [thrusters] layout", name)
    return vehicle


def _connection(m: _Reader) -> str:
    c = m.get("connection", "udpin:0.0.0.0:14551")
    if not isinstance(c, str) or not c.strip():
        expected = (
            "a pymavlink connection string such as 'udpin:0.0.0.0:14551', "
            "'tcp:192.168.2.2:5760' or '/dev/ttyACM0'"
        )
        raise m.error("connection", expected, c)
    prefix, sep, rest = c.partition(":")
    if sep and prefix in _UDP_TCP_PREFIXES:
        host, sep2, port = rest.rpartition(":")
        if not sep2 or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise m.error("connection", f"'{prefix}:HOST:PORT' with a port 1..65535", c)
    elif not sep and importlib.util.find_spec("serial") is None:
        # pymavlink opens anything else as a serial device, through pyserial
        raise m.error("connection", "a serial device with the pyserial package installed "
                      "(it is not), or udpin:/udpout:/tcp:HOST:PORT", c)  # fmt: skip
    return c


def _thruster_settings(t: _Reader, vehicle: VehicleParams, mode: OutputMode) -> ThrusterSettings:
    t.only({"channels", "sense", "pwm_min", "pwm_max"})
    n = len(vehicle.thrusters)
    default_channels = list(range(1, n + 1)) if n <= _RC_CHANNELS else []
    channels = t.get("channels", default_channels)
    ok = (isinstance(channels, list) and all(type(c) is int for c in channels)
          and all(1 <= c <= _RC_CHANNELS for c in channels))  # fmt: skip
    if not ok:
        raise t.error("channels", f"a list of RC channel numbers 1..{_RC_CHANNELS}", channels)
    if mode is OutputMode.THRUSTERS or "channels" in t.data:
        if len(channels) != n:
            raise t.error("channels", f"one channel per thruster ({n} in {vehicle.name})", channels)
        if len(set(channels)) != len(channels):
            raise t.error("channels", "distinct channels", channels)
    sense_raw = t.get("sense", "ardusub")
    sense: tuple[float, ...] | None
    if sense_raw == "ardusub":
        sense = None
        if mode is OutputMode.THRUSTERS:
            _check_pilot_geometry(vehicle, t, key="sense")
    else:
        ok = (isinstance(sense_raw, list) and len(sense_raw) == n
              and all(type(v) is int and v in (-1, 1) for v in sense_raw))  # fmt: skip
        if not ok:
            raise t.error("sense", f"'ardusub' or a list of {n} values +1 or -1", sense_raw)
        sense = tuple(float(v) for v in sense_raw)
    pwm_min = t.integer("pwm_min", 1100, lo=1100, hi=1499)
    pwm_max = t.integer("pwm_max", 1900, lo=1501, hi=1900)
    return ThrusterSettings(channels=tuple(channels), sense=sense, pwm_min=pwm_min, pwm_max=pwm_max)


def _check_pilot_geometry(vehicle: VehicleParams, r: _Reader, key: str = "mode") -> None:
    """ArduSub's VECTORED_6DOF frame must fit the vehicle's thrusters (8, in ArduSub's order)."""
    n = len(vehicle.thrusters)
    if n != 8:
        raise r.error(key, f"a vehicle with the 8 thrusters of ArduSub's VECTORED_6DOF frame "
                      f"(or mode 'thrusters' with explicit sense), got {n} thrusters in "
                      f"{vehicle.name}", r.get(key))  # fmt: skip
    try:
        Mixer.vectored_6dof(vehicle.B_config)
    except ConfigError as err:
        msg = f"{r.name(key)}: the vehicle's thrusters do not fit ArduSub's VECTORED_6DOF: {err}"
        raise ConfigError(msg) from None


class _Reader:
    """Typed access to one TOML table; errors name the file (or flag), table and field."""

    def __init__(self, data: object, path: str, section: str, flags: Mapping[str, str]) -> None:
        self.path = path
        self.section = section
        self.flags = flags
        if not isinstance(data, dict):
            msg = f"{path}: [{section}]: expected a table, got {type(data).__name__} {data!r:.60}"
            raise ConfigError(msg)
        self.data: dict[str, Any] = data

    def name(self, key: str) -> str:
        dotted = f"{self.section}.{key}" if self.section else key
        if dotted in self.flags:
            return f"{self.flags[dotted]} (overriding {self.path}: {self._field(key)})"
        return f"{self.path}: {self._field(key)}"

    def _field(self, key: str) -> str:
        return f"[{self.section}] {key}" if self.section else key

    def error(self, key: str, expected: str, got: object) -> ConfigError:
        return ConfigError(f"{self.name(key)}: expected {expected}, got {got!r}")

    def get(self, key: str, default: Any = None) -> Any:
        return self.data.get(key, default)

    def only(self, allowed: set[str]) -> None:
        unknown = sorted(set(self.data) - allowed)
        if unknown:
            where = f"[{self.section}]" if self.section else "the top level"
            msg = (f"{self.path}: {where}: unknown key {unknown[0]!r} (expected one of "
                   f"{', '.join(sorted(allowed))})")  # fmt: skip
            raise ConfigError(msg)

    def table(self, key: str) -> _Reader:
        sub = f"{self.section}.{key}" if self.section else key
        return _Reader(self.data.get(key, {}), self.path, sub, self.flags)

    def number(self, key: str, default: float, *, lo: float, hi: float) -> float:
        v = self.data.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise self.error(key, f"a number in [{lo:g}, {hi:g}]", v)
        if not lo <= v <= hi:
            raise self.error(key, f"a number in [{lo:g}, {hi:g}]", v)
        return float(v)

    def integer(self, key: str, default: int, *, lo: int, hi: int | None = None) -> int:
        v = self.data.get(key, default)
        top = "" if hi is None else f"..{hi}"
        if type(v) is not int or v < lo or (hi is not None and v > hi):
            raise self.error(key, f"an integer {lo}{top}", v)
        return v

    def boolean(self, key: str, default: bool) -> bool:
        v = self.data.get(key, default)
        if type(v) is not bool:
            raise self.error(key, "true or false", v)
        return v

    def choice(self, key: str, enum: type[StrEnum], default: StrEnum) -> Any:
        v = self.data.get(key, default.value)
        try:
            return enum(v)
        except ValueError:
            raise self.error(key, f"one of {', '.join(repr(m.value) for m in enum)}", v) from None
