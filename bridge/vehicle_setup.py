"""The vehicle read back before arming: what the firmware and its parameters mean for the mapping.

Pure: ``assess(version, params, config)`` turns AUTOPILOT_VERSION's flight_sw_version and the
parameters read (PARAM_VALUE) into a ``Preflight``: the ``VehicleSetup`` the mapper is built
from, and every finding, each naming the parameter, its value and what is needed. A fatal
finding means the model cannot represent the vehicle: the bridge does not arm or send.

The rules, from ArduPilot's source (ArduSub/mode_manual.cpp, joystick.cpp, GCS_Mavlink.cpp /
GCS_MAVLink_Sub.cpp, failsafe.cpp, libraries/AP_Motors/AP_Motors6DOF.cpp,
libraries/SRV_Channel/SRV_Channel_aux.cpp; ardusub_sim/SOURCES.md has the commits):

- MANUAL feeds ``channel_throttle->norm_input()`` as throttle up to 4.5 and
  ``(norm_input() + 1) / 2`` after; the motors mix ``2 (throttle - 0.5)``. The bridge's channel
  arithmetic (input = (channel - 1500) / 400) holds when RC3 is 1100..1900 with its trim at
  1100 on the older firmware and at 1500 on the newer; the other five at 1100/1500/1900.
- MOT_n_DIRECTION multiplies motor n's mixer output before the clamp: the mixer is built with
  it, so a reversed motor runs on the other side of the T200 curve.
- MANUAL_CONTROL x, y, r are scaled by the joystick gain (0.4 gain us per unit), z by
  0.8 gain JS_THR_GAIN; the gain starts from JS_GAIN_* and follows the buttons (PilotGain).
  Pitch and roll: an RC override of channels 1, 2 after each MANUAL_CONTROL (which rewrites
  them), or from 4.6 on MANUAL_CONTROL s, t (us, not scaled by the gain).
- Yaw is scaled by ACRO_YAW_P / 4.5 in MANUAL.
- On 4.0 an RC_CHANNELS_OVERRIDE does not refresh the pilot-input timer: rc_override transport
  would be failsafed.
- FS_PILOT_INPUT 0 leaves a dead bridge's last override in place (with no receiver it never
  expires); the failsafe's neutral covers only RC channels 1..6, and RC passthrough outputs
  (SERVOn_FUNCTION 51..66) are not gated by arming.
- From 4.6 the motors may linearise thrust (MOT_THST_EXPO, MOT_SPIN_MIN/MAX) and slew
  (MOT_SLEW_UP/DN_TIME): the bridge's inversion holds only with both off.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Final

from bridge.config import BridgeConfig, OutputMode, PilotTransport

__all__ = [
    "ACRO_YAW_P_BUILTIN",
    "OPTIONAL_PARAMETERS",
    "Finding",
    "Preflight",
    "VehicleSetup",
    "assess",
    "generation_of",
    "parameters_to_read",
    "version_text",
]

ACRO_YAW_P_BUILTIN: Final = 4.5
"""ArduSub's compile-time ACRO_YAW_P, which MANUAL divides the parameter by."""
FRAME_VECTORED_6DOF: Final = 2
MOTOR1_FUNCTION: Final = 33
RCIN1_FUNCTION: Final = 51
FS_PILOT_INPUT_NAMES: Final = {0: "disabled", 1: "warn only", 2: "disarm"}

OLD, MID, NEW = "4.0", "4.1", "4.6"
"""Firmware generations: up to 4.0; 4.1 to 4.5; 4.6 and later."""


def generation_of(version: tuple[int, int, int]) -> str:
    """The generation of a firmware version (major, minor, patch)."""
    if version < (4, 1, 0):
        return OLD
    if version < (4, 6, 0):
        return MID
    return NEW


def version_text(flight_sw_version: int) -> tuple[int, int, int]:
    """(major, minor, patch) of AUTOPILOT_VERSION.flight_sw_version."""
    return (flight_sw_version >> 24 & 0xFF, flight_sw_version >> 16 & 0xFF,
            flight_sw_version >> 8 & 0xFF)  # fmt: skip


def parameters_to_read(generation: str, n_motors: int = 8) -> list[str]:
    """Every parameter the mapping depends on, for ``generation`` (both GCS id names)."""
    names = ["FRAME_CONFIG", "SYSID_MYGCS", "MAV_GCS_SYSID", "MOT_PWM_MIN", "MOT_PWM_MAX",
             "JS_GAIN_DEFAULT", "JS_GAIN_MAX", "JS_GAIN_MIN", "JS_GAIN_STEPS", "JS_THR_GAIN",
             "ACRO_YAW_P", "FS_PILOT_INPUT", "FS_PILOT_TIMEOUT", "FS_GCS_ENABLE",
             "RC_OVERRIDE_TIME"]  # fmt: skip
    for c in range(1, 7):
        names += [f"RC{c}_MIN", f"RC{c}_MAX", f"RC{c}_TRIM", f"RC{c}_DZ"]
    for i in range(1, n_motors + 1):
        names += [f"MOT_{i}_DIRECTION"]
    for n in range(1, 17):
        names += [f"SERVO{n}_FUNCTION"]
    if generation == NEW:
        names += ["MOT_THST_EXPO", "MOT_SPIN_MIN", "MOT_SPIN_MAX", "MOT_SLEW_UP_TIME",
                  "MOT_SLEW_DN_TIME"]  # fmt: skip
    return names


OPTIONAL_PARAMETERS: Final = frozenset(
    {
        "SYSID_MYGCS",
        "MAV_GCS_SYSID",
        "RC_OVERRIDE_TIME",
        "FS_GCS_ENABLE",
        *(f"SERVO{n}_FUNCTION" for n in range(9, 17)),
        *(f"RC{c}_DZ" for c in range(1, 7)),
    }
)
"""Parameters whose absence is no finding (a name only some generations have, or unused)."""


@dataclass(frozen=True, slots=True)
class Finding:
    """One thing the preflight found: the parameter, its value, and what is needed or meant."""

    parameter: str
    value: str
    need: str
    fatal: bool

    def __str__(self) -> str:
        what = "REFUSED" if self.fatal else "note"
        return f"{what}: {self.parameter} = {self.value}: {self.need}"


@dataclass(frozen=True, slots=True)
class VehicleSetup:
    """What the mapper is built from.

    Attributes:
        generation: "4.0", "4.1" or "4.6".
        version: (major, minor, patch).
        directions: MOT_n_DIRECTION, +1/-1 per motor.
        gain: the joystick gain (boot value from JS_GAIN_*, then PilotGain).
        throttle_gain: JS_THR_GAIN.
        yaw_scale: ACRO_YAW_P / 4.5 (MANUAL's yaw input per unit of channel).
        manual_control_st: MANUAL_CONTROL s, t carry pitch and roll.
        rc_override_is_pilot_input: RC_CHANNELS_OVERRIDE refreshes the pilot-input timer.
        failsafe_timeout: FS_PILOT_TIMEOUT, s.
    """

    generation: str
    version: tuple[int, int, int]
    directions: tuple[float, ...]
    gain: float = 1.0
    throttle_gain: float = 1.0
    yaw_scale: float = 1.0
    manual_control_st: bool = False
    rc_override_is_pilot_input: bool = True
    failsafe_timeout: float = 3.0


@dataclass(frozen=True, slots=True)
class Preflight:
    """The assessment: ``setup`` (None when something needed is missing) and the findings."""

    setup: VehicleSetup | None
    findings: tuple[Finding, ...]
    params: Mapping[str, float]

    @property
    def ok(self) -> bool:
        return self.setup is not None and not any(f.fatal for f in self.findings)

    def report(self) -> str:
        """The human-readable preflight report (one line per finding)."""
        s = self.setup
        lines = [f"preflight: {'OK' if self.ok else 'REFUSED'}"]
        if s is not None:
            v = ".".join(str(x) for x in s.version)
            lines.append(f"  firmware {v} (generation {s.generation}); motor directions "
                         f"{[int(d) for d in s.directions]}; joystick gain {s.gain:g}, "
                         f"throttle gain {s.throttle_gain:g}, yaw scale {s.yaw_scale:g}; "
                         f"roll/pitch by {'MANUAL_CONTROL s, t' if s.manual_control_st else 'RC override'}; "  # noqa: E501
                         f"pilot-input failsafe after {s.failsafe_timeout:g} s")  # fmt: skip
        lines += [f"  {f}" for f in self.findings]
        return "\n".join(lines)


def _boot_gain(p: Mapping[str, float]) -> float:
    default, lo, hi = p["JS_GAIN_DEFAULT"], p["JS_GAIN_MIN"], p["JS_GAIN_MAX"]
    steps = max(int(p["JS_GAIN_STEPS"]), 1)
    if steps == 1 or lo - 0.01 < default < hi + 0.01:
        g = min(max(default, lo), hi)
    else:
        g = lo + (steps // 2 - 1) * (hi - lo) / (steps - 1)
    return min(max(g, 0.1), 1.0)


def _fmt(v: float | None) -> str:
    if v is None:
        return "(not read)"
    return str(int(v)) if float(v).is_integer() else f"{v:g}"


def assess(flight_sw_version: int | None, params: Mapping[str, float],
           config: BridgeConfig) -> Preflight:  # fmt: skip
    """The preflight of a vehicle reporting ``flight_sw_version`` and ``params``."""
    out: list[Finding] = []

    def refuse(name: str, need: str) -> None:
        out.append(Finding(name, _fmt(params.get(name)), need, fatal=True))

    def note(name: str, need: str) -> None:
        out.append(Finding(name, _fmt(params.get(name)), need, fatal=False))

    if flight_sw_version is None:
        out.append(Finding("AUTOPILOT_VERSION", "(no answer)", "the firmware version decides the "
                           "throttle mapping, the roll/pitch transport and the failsafe's rules",
                           fatal=True))  # fmt: skip
        return Preflight(None, tuple(out), dict(params))
    version = version_text(flight_sw_version)
    gen = generation_of(version)
    n = config.vehicle.B_config.shape[1]
    missing = [k for k in parameters_to_read(gen, n)
               if k not in params and k not in OPTIONAL_PARAMETERS]  # fmt: skip
    for name in missing:
        refuse(name, "not read from the vehicle: the mapping depends on it")
    if missing:
        return Preflight(None, tuple(out), dict(params))

    if int(params["FRAME_CONFIG"]) != FRAME_VECTORED_6DOF:
        refuse("FRAME_CONFIG", f"needs {FRAME_VECTORED_6DOF} (VECTORED_6DOF): the only frame "
               "whose mixer the bridge models")  # fmt: skip
    gcs_names = [k for k in ("MAV_GCS_SYSID", "SYSID_MYGCS") if k in params]
    if not gcs_names:
        out.append(
            Finding(
                "SYSID_MYGCS / MAV_GCS_SYSID",
                "(not read)",
                "the GCS system id decides whose pilot input the vehicle takes",
                fatal=True,
            )
        )
    elif int(params[gcs_names[0]]) != config.mavlink.system_id:
        refuse(gcs_names[0], f"needs {config.mavlink.system_id}, the bridge's --system-id: "
               "the vehicle ignores pilot input from any other system")  # fmt: skip

    trim3 = 1500 if gen == NEW else 1100
    for c in range(1, 7):
        want = (1100, 1900, trim3 if c == 3 else 1500)
        for name, w in zip((f"RC{c}_MIN", f"RC{c}_MAX", f"RC{c}_TRIM"), want, strict=True):
            if int(params[name]) != w:
                why = (f"throttle neutral is norm_input {'0' if gen == NEW else '0.5'} on "
                       f"firmware {'4.6+' if gen == NEW else 'up to 4.5'}, i.e. RC3_TRIM {trim3}"
                       if name == "RC3_TRIM" else
                       "the bridge's channels map 1100/1500/1900 us to -1/0/+1")  # fmt: skip
                refuse(name, f"needs {w}: {why}")
    for name in ("MOT_PWM_MIN", "MOT_PWM_MAX"):
        w = 1100 if name.endswith("MIN") else 1900
        if int(params[name]) != w:
            refuse(name, f"needs {w}: the T200 curve and PWM = 1500 + 400 output assume "
                   "1100..1900 us")  # fmt: skip
    directions = []
    for i in range(1, n + 1):
        d = params[f"MOT_{i}_DIRECTION"]
        if d not in (1.0, -1.0):
            refuse(f"MOT_{i}_DIRECTION", "needs 1 or -1")
        directions.append(-1.0 if d < 0 else 1.0)
    if any(d < 0 for d in directions):
        note(
            "MOT_n_DIRECTION",
            f"{[int(d) for d in directions]}: reversed motors are mixed "
            "with their direction (their thrust comes from the other side of the T200 curve)",
        )
    if gen == NEW:
        for name, ok in (("MOT_THST_EXPO", abs(params["MOT_THST_EXPO"]) < 0.001),
                         ("MOT_SPIN_MIN", params["MOT_SPIN_MIN"] == 0.0),
                         ("MOT_SPIN_MAX", params["MOT_SPIN_MAX"] == 1.0),
                         ("MOT_SLEW_UP_TIME", params["MOT_SLEW_UP_TIME"] <= 0.0),
                         ("MOT_SLEW_DN_TIME", params["MOT_SLEW_DN_TIME"] <= 0.0)):  # fmt: skip
            if not ok:
                refuse(name, "needs 0 (1 for MOT_SPIN_MAX): thrust linearisation and the slew "
                       "limiter are not in the bridge's inverse")  # fmt: skip
    yaw_p = params["ACRO_YAW_P"]
    if yaw_p <= 0:
        refuse("ACRO_YAW_P", "needs > 0: MANUAL scales yaw by ACRO_YAW_P / 4.5")
    elif yaw_p != ACRO_YAW_P_BUILTIN:
        note("ACRO_YAW_P", f"MANUAL's yaw is the channel times {yaw_p / ACRO_YAW_P_BUILTIN:g}; "
             "the bridge divides by it")  # fmt: skip
    gain = _boot_gain(params)
    thr_gain = params["JS_THR_GAIN"]
    if thr_gain <= 0:
        refuse("JS_THR_GAIN", "needs > 0")
    pilot = config.output.mode is OutputMode.PILOT
    transport = config.output.pilot.transport
    if pilot and transport is PilotTransport.MANUAL_CONTROL and gain * max(thr_gain, 1.0) < 1.0:
        note("JS_GAIN_DEFAULT", f"the joystick gain starts at {gain:g}: MANUAL_CONTROL reaches "
             f"{gain:g} of full scale on x, y, r (the bridge follows PilotGain)")  # fmt: skip

    fs = int(params["FS_PILOT_INPUT"])
    if fs not in (1, 2):
        refuse(
            "FS_PILOT_INPUT",
            "needs 1 (neutral) or 2 (disarm): with the failsafe off a dead "
            "bridge leaves its last override in place (no receiver: it never expires)",
        )
    timeout = params["FS_PILOT_TIMEOUT"]
    if not 0 < timeout <= 10:
        refuse("FS_PILOT_TIMEOUT", "needs 0 < timeout <= 10 s: how long a dead bridge's last "
               "command lasts")  # fmt: skip
    rc_is_input = gen != OLD
    if pilot and transport is PilotTransport.RC_OVERRIDE and not rc_is_input:
        refuse("FS_PILOT_INPUT", f"{FS_PILOT_INPUT_NAMES.get(fs, '?')} with transport "
               f"rc_override: on firmware {'.'.join(map(str, version))} RC_CHANNELS_OVERRIDE does "
               "not count as pilot input, the failsafe fires after FS_PILOT_TIMEOUT: use "
               'transport = "manual_control"')  # fmt: skip
    if pilot and transport is PilotTransport.MANUAL_CONTROL and gen != NEW:
        note(
            "transport",
            f"manual_control on firmware {'.'.join(map(str, version))}: roll and "
            "pitch ride on an RC override after each MANUAL_CONTROL, which rewrites channels "
            "1, 2; an RC read between the two sees them neutral"
            + ('; transport = "rc_override" has no such race' if rc_is_input else ""),
        )

    functions = {k: int(params[f"SERVO{k}_FUNCTION"]) for k in range(1, 17)
                 if f"SERVO{k}_FUNCTION" in params}  # fmt: skip
    passthrough = {k: f - RCIN1_FUNCTION + 1 for k, f in functions.items()
                   if RCIN1_FUNCTION <= f < RCIN1_FUNCTION + 16}  # fmt: skip
    if pilot:
        for m in range(1, n + 1):
            if MOTOR1_FUNCTION + m - 1 not in functions.values():
                refuse("SERVOn_FUNCTION", f"no output has Motor{m} ({MOTOR1_FUNCTION + m - 1}): "
                       "the mixer's motor has nowhere to go")  # fmt: skip
        for k, c in passthrough.items():
            if c <= 6:
                refuse(f"SERVO{k}_FUNCTION", f"needs no RCIN{c}: RC channel {c} carries a pilot "
                       "input, and passthrough runs it whether armed or not")  # fmt: skip
    else:
        channels = config.output.thrusters.channels
        for i, c in enumerate(channels, start=1):
            outs = [k for k, pc in passthrough.items() if pc == c]
            if not outs:
                refuse(f"thruster {i}", f"no SERVOn_FUNCTION is RCIN{c} ({RCIN1_FUNCTION + c - 1})"
                       ": its override drives nothing")  # fmt: skip
            if c > 6:
                refuse(f"thruster {i} (RC channel {c})", "the pilot-input failsafe neutralises "
                       "RC channels 1..6 only and passthrough is not gated by arming: a dead "
                       "bridge leaves this thruster running. Thrusters mode needs every thruster "
                       "on channels 1..6, which 8 thrusters cannot be")  # fmt: skip
            elif gen == NEW and int(params[f"RC{c}_TRIM"]) != 1500:
                refuse(f"RC{c}_TRIM", "needs 1500: the failsafe's neutral puts the channel at "
                       "its trim, and this channel drives a thruster directly")  # fmt: skip
    if "FS_GCS_ENABLE" in params and int(params["FS_GCS_ENABLE"]) != 0:
        note("FS_GCS_ENABLE", "the GCS failsafe also acts when the bridge's heartbeats stop")

    setup = VehicleSetup(
        generation=gen, version=version, directions=tuple(directions), gain=gain,
        throttle_gain=thr_gain if thr_gain > 0 else 1.0,
        yaw_scale=yaw_p / ACRO_YAW_P_BUILTIN if yaw_p > 0 else 1.0,
        manual_control_st=gen == NEW, rc_override_is_pilot_input=rc_is_input,
        failsafe_timeout=timeout)  # fmt: skip
    return Preflight(setup, tuple(out), dict(params))


def gain_changed(setup: VehicleSetup, gain: float) -> VehicleSetup:
    """``setup`` with the joystick gain the vehicle now reports (PilotGain)."""
    from dataclasses import replace

    return replace(setup, gain=min(max(gain, 0.1), 1.0))
