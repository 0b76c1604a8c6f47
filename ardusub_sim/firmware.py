"""ArduSub's pilot-input pipeline as pure functions, per firmware generation.

Written from ArduPilot's source (the files and commits are in ``ardusub_sim/SOURCES.md``), and
on purpose sharing no code with ``bridge/``: the bridge inverts this arithmetic, this module
runs it forwards, and a misreading of the firmware in one does not pass unnoticed in both.

    MANUAL_CONTROL (x, y, z, r[, s, t])  --joystick.cpp-->  RC channels 1..6 (us)
    RC_CHANNELS_OVERRIDE                 -------------->  RC channels
    channels --norm_input (RCn_MIN/MAX/TRIM)--> MANUAL mode (mode_manual.cpp) --> six inputs
    inputs --VECTORED_6DOF (AP_Motors6DOF.cpp), MOT_n_DIRECTION inside--> outputs in [-1, 1]
    [generation 4.6: thrust linearisation and slew] --> PWM (MOT_PWM_MIN/MAX) --> T200 thrust

Channels are numbered 1..n here (RCMAP defaults: 1 pitch, 2 roll, 3 throttle, 4 yaw,
5 forward, 6 lateral). Inputs are ordered (roll, pitch, yaw, throttle, forward, lateral), the
order of ``add_motor_raw_6dof``'s factors; throttle here is already the bidirectional value
``get_throttle_bidirectional`` gives (-1 full down ... +1 full up, 0 neutral).

Not modelled: buttons other than the gain ones, input hold and the trims they set, the
throttle filter's dynamics (MANUAL's throttle is taken as settled), battery current limiting.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Final

__all__ = [
    "FEATURES",
    "FRAME_VECTORED_6DOF",
    "SERVO_MOTOR1",
    "SERVO_RCIN1",
    "VECTORED_6DOF",
    "Features",
    "Generation",
    "boot_gain",
    "default_params",
    "flight_sw_version",
    "manual_control_channels",
    "manual_mode_inputs",
    "motor_pwm",
    "norm_input",
    "slew",
    "thrust_to_actuator",
    "vectored_6dof",
]

FRAME_VECTORED_6DOF: Final = 2
"""FRAME_CONFIG of SUB_FRAME_VECTORED_6DOF (sub_frame_t: BLUEROV1 0, VECTORED 1, ... 2)."""
SERVO_MOTOR1: Final = 33
"""SERVOn_FUNCTION of Motor1 (Motor1..8 = 33..40)."""
SERVO_RCIN1: Final = 51
"""SERVOn_FUNCTION of RCIN1 (RC passthrough RCIN1..16 = 51..66)."""
ACRO_YAW_P_DEFAULT: Final = 4.5
"""ArduSub's compile-time ACRO_YAW_P; MANUAL scales yaw by the parameter over this."""

VECTORED_6DOF: Final = (
    # roll, pitch, yaw, throttle, forward, lateral  (AP_Motors6DOF::setup_motors)
    (0.0, 0.0, 1.0, 0.0, -1.0, 1.0),
    (0.0, 0.0, -1.0, 0.0, -1.0, -1.0),
    (0.0, 0.0, -1.0, 0.0, 1.0, 1.0),
    (0.0, 0.0, 1.0, 0.0, 1.0, -1.0),
    (1.0, -1.0, 0.0, -1.0, 0.0, 0.0),
    (-1.0, -1.0, 0.0, -1.0, 0.0, 0.0),
    (1.0, 1.0, 0.0, -1.0, 0.0, 0.0),
    (-1.0, 1.0, 0.0, -1.0, 0.0, 0.0),
)
"""SUB_FRAME_VECTORED_6DOF factors, motors 1..8."""


class Generation(StrEnum):
    """A firmware generation: a set of the behaviours in ``Features``."""

    V4_0 = "4.0"
    """RC_CHANNELS_OVERRIDE is no pilot input; throttle from norm_input (RC3_TRIM = RC3_MIN)."""
    V4_1 = "4.1"
    """4.1 up to 4.5: RC_CHANNELS_OVERRIDE counts as pilot input again; otherwise as 4.0."""
    V4_6 = "4.6"
    """Newer: MANUAL_CONTROL s/t, throttle (norm_input + 1) / 2 (RC3_TRIM 1500), per-side PWM
    ranges, thrust linearisation and slew, neutral controls at the channels' trims,
    MAV_GCS_SYSID."""


@dataclass(frozen=True, slots=True)
class Features:
    """What distinguishes one generation's arithmetic from another's.

    Attributes:
        version: (major, minor, patch) reported in AUTOPILOT_VERSION.
        rc_override_is_pilot_input: RC_CHANNELS_OVERRIDE refreshes the pilot-input timer.
        manual_control_st: MANUAL_CONTROL's s, t drive channels 1 (pitch) and 2 (roll).
        throttle_half_offset: MANUAL feeds (norm_input + 1) / 2 as throttle, else norm_input.
        pwm_per_side: PWM = 1500 + out (MAX - 1500) or (1500 - MIN) per side; else 1500 + 400
            out within MIN..MAX.
        thrust_linearisation: MOT_THST_EXPO, MOT_SPIN_MIN/MAX and the slew limiter apply.
        neutral_at_trim: the failsafe's neutral controls put channels 1..6 at RCn_TRIM (else
            override them to 1500).
        gcs_sysid_param: the parameter naming the GCS whose pilot input is taken.
    """

    version: tuple[int, int, int]
    rc_override_is_pilot_input: bool
    manual_control_st: bool
    throttle_half_offset: bool
    pwm_per_side: bool
    thrust_linearisation: bool
    neutral_at_trim: bool
    gcs_sysid_param: str


FEATURES: Final[Mapping[Generation, Features]] = {
    Generation.V4_0: Features((4, 0, 0), rc_override_is_pilot_input=False,
                              manual_control_st=False, throttle_half_offset=False,
                              pwm_per_side=False, thrust_linearisation=False,
                              neutral_at_trim=False, gcs_sysid_param="SYSID_MYGCS"),
    Generation.V4_1: Features((4, 1, 2), rc_override_is_pilot_input=True,
                              manual_control_st=False, throttle_half_offset=False,
                              pwm_per_side=False, thrust_linearisation=False,
                              neutral_at_trim=False, gcs_sysid_param="SYSID_MYGCS"),
    Generation.V4_6: Features((4, 6, 0), rc_override_is_pilot_input=True,
                              manual_control_st=True, throttle_half_offset=True,
                              pwm_per_side=True, thrust_linearisation=True,
                              neutral_at_trim=True, gcs_sysid_param="MAV_GCS_SYSID"),
}  # fmt: skip

FIRMWARE_VERSION_TYPE_OFFICIAL: Final = 255


def flight_sw_version(gen: Generation) -> int:
    """AUTOPILOT_VERSION.flight_sw_version: major << 24 | minor << 16 | patch << 8 | type."""
    major, minor, patch = FEATURES[gen].version
    return major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE_OFFICIAL


def default_params(gen: Generation) -> dict[str, float]:
    """A BlueROV2 Heavy as set up for ``gen``: the parameters the pipeline reads."""
    f = FEATURES[gen]
    p: dict[str, float] = {
        "FRAME_CONFIG": float(FRAME_VECTORED_6DOF),
        "SYSID_THISMAV": 1.0,
        f.gcs_sysid_param: 255.0,
    }
    for c in range(1, 7):
        p[f"RC{c}_MIN"], p[f"RC{c}_MAX"], p[f"RC{c}_TRIM"], p[f"RC{c}_DZ"] = 1100, 1900, 1500, 0
    if not f.throttle_half_offset:
        p["RC3_TRIM"] = 1100.0  # throttle neutral needs norm_input = 0.5
    p |= {
        "MOT_PWM_MIN": 1100.0,
        "MOT_PWM_MAX": 1900.0,
        "JS_GAIN_DEFAULT": 0.5,
        "JS_GAIN_MAX": 1.0,
        "JS_GAIN_MIN": 0.25,
        "JS_GAIN_STEPS": 4.0,
        "JS_THR_GAIN": 1.0,
        "ACRO_YAW_P": ACRO_YAW_P_DEFAULT,
        "FS_PILOT_INPUT": 2.0,
        "FS_PILOT_TIMEOUT": 3.0,
        "FS_GCS_ENABLE": 0.0,
        "RC_OVERRIDE_TIME": 3.0,
    }
    for i in range(1, 9):
        p[f"MOT_{i}_DIRECTION"] = 1.0
        p[f"SERVO{i}_FUNCTION"] = float(SERVO_MOTOR1 + i - 1)
    if f.thrust_linearisation:
        p |= {
            "MOT_THST_EXPO": 0.0,
            "MOT_SPIN_MIN": 0.0,
            "MOT_SPIN_MAX": 1.0,
            "MOT_SLEW_UP_TIME": 0.0,
            "MOT_SLEW_DN_TIME": 0.0,
        }
    return p


def _constrain_int16(v: float, lo: int, hi: int) -> int:
    """constrain_int16(v, lo, hi): C's float -> int16 conversion truncates toward zero."""
    return min(max(int(v), lo), hi)


def boot_gain(params: Mapping[str, float]) -> float:
    """The joystick gain at boot (``Sub::init_joystick``)."""
    default, lo, hi = params["JS_GAIN_DEFAULT"], params["JS_GAIN_MIN"], params["JS_GAIN_MAX"]
    steps = max(int(params["JS_GAIN_STEPS"]), 1)
    if steps == 1 or lo - 0.01 < default < hi + 0.01:
        gain = min(max(default, lo), hi)
    else:
        gain = lo + (steps // 2 - 1) * (hi - lo) / (steps - 1)
    return min(max(gain, 0.1), 1.0)


def gain_step(gain: float, params: Mapping[str, float], up: bool) -> float:
    """The gain after one k_gain_inc (``up``) or k_gain_dec button press."""
    lo = min(max(params["JS_GAIN_MIN"], 0.1), 0.8)
    hi = min(max(params["JS_GAIN_MAX"], lo), 1.0)
    steps = min(max(int(params["JS_GAIN_STEPS"]), 1), 10)
    if steps == 1:
        return min(max(params["JS_GAIN_DEFAULT"], lo), hi)
    d = (hi - lo) / (steps - 1)
    return min(max(gain + (d if up else -d), lo), hi)


def manual_control_channels(x: int, y: int, z: int, r: int, *, gain: float, thr_gain: float,
                            features: Features, s: int = 0, t: int = 0,
                            extensions: int = 0) -> tuple[int, ...]:  # fmt: skip
    """RC channels 1..6 (us) that ``transform_manual_control_to_rc_override`` sets.

    Without trims or input hold (both zero). ``s`` (pitch) and ``t`` (roll) count only where the
    generation has them and the sender flags them in ``extensions`` (bits 0, 1); they are added
    in us, without the gain.
    """
    rpy_scale = 0.4 * gain
    throttle_scale = 0.8 * gain * thr_gain
    throttle_base = int(1500 - 500 * throttle_scale)  # int16_t in joystick.cpp
    pitch = s if features.manual_control_st and extensions & 1 else 0
    roll = t if features.manual_control_st and extensions & 2 else 0
    return (_constrain_int16(pitch + 1500, 1100, 1900),
            _constrain_int16(roll + 1500, 1100, 1900),
            _constrain_int16(z * throttle_scale + throttle_base, 1100, 1900),
            _constrain_int16(r * rpy_scale + 1500, 1100, 1900),
            _constrain_int16(x * rpy_scale + 1500, 1100, 1900),
            _constrain_int16(y * rpy_scale + 1500, 1100, 1900))  # fmt: skip


def norm_input(radio_in: float, rc_min: float, rc_max: float, trim: float) -> float:
    """``RC_Channel::norm_input``: -1..1 about the trim, each side scaled by its own range."""
    if radio_in < trim:
        if rc_min >= trim:
            return 0.0
        v = (radio_in - trim) / (trim - rc_min)
    else:
        if rc_max <= trim:
            return 0.0
        v = (radio_in - trim) / (rc_max - trim)
    return min(max(v, -1.0), 1.0)


def manual_mode_inputs(channels: Sequence[float], params: Mapping[str, float],
                       features: Features) -> tuple[float, ...]:  # fmt: skip
    """MANUAL mode's six mixer inputs (roll, pitch, yaw, throttle, forward, lateral).

    ``channels``: RC channels 1..6 (us). Throttle is returned bidirectional: the motors take
    ``set_throttle(v)``, constrain it to 0..1 and mix ``2 (v - 0.5)``.
    """

    def n(c: int) -> float:
        return norm_input(channels[c - 1], params[f"RC{c}_MIN"], params[f"RC{c}_MAX"],
                          params[f"RC{c}_TRIM"])  # fmt: skip

    throttle_in = (n(3) + 1.0) / 2.0 if features.throttle_half_offset else n(3)
    throttle = min(max(2.0 * (min(max(throttle_in, 0.0), 1.0) - 0.5), -1.0), 1.0)
    yaw = n(4) * params["ACRO_YAW_P"] / ACRO_YAW_P_DEFAULT
    return (n(2), n(1), yaw, throttle, n(5), n(6))


def vectored_6dof(inputs: Sequence[float], directions: Sequence[float]) -> tuple[float, ...]:
    """``output_armed_stabilizing_vectored_6dof``: motor outputs in [-1, 1], motors 1..8.

    Vertical (roll, pitch, throttle) and horizontal (yaw, forward, lateral) sums are each
    divided by max(1, their largest magnitude); the motor's direction multiplies the sum before
    the clamp.
    """
    roll, pitch, yaw, throttle, forward, lateral = inputs
    rpt = [f[0] * roll + f[1] * pitch + f[3] * throttle for f in VECTORED_6DOF]
    yfl = [f[2] * yaw + f[4] * forward + f[5] * lateral for f in VECTORED_6DOF]
    rpt_max = max(1.0, *(abs(v) for v in rpt))
    yfl_max = max(1.0, *(abs(v) for v in yfl))
    return tuple(min(max(d * (a / rpt_max + b / yfl_max), -1.0), 1.0)
                 for a, b, d in zip(rpt, yfl, directions, strict=True))  # fmt: skip


def thrust_to_actuator(thrust: float, expo: float, spin_min: float, spin_max: float) -> float:
    """``Thrust_Linearization::thrust_to_actuator`` of |thrust| in 0..1 (no battery scaling)."""
    thrust = min(max(thrust, 0.0), 1.0)
    if abs(expo) < 0.001:
        ratio = thrust
    else:
        ratio = ((expo - 1.0) + math.sqrt(max((1.0 - expo) ** 2 + 4.0 * expo * thrust, 0.0))
                 ) / (2.0 * expo)  # fmt: skip
    return spin_min + (spin_max - spin_min) * min(max(ratio, 0.0), 1.0)


def slew(current: float, desired: float, dt: float, up_time: float, dn_time: float) -> float:
    """``AP_Motors6DOF::set_actuator_bidirectional_slew``: the actuator after one period dt.

    Magnitude rises by at most dt / up_time and falls by at most dt / dn_time a period (times
    constrained to 0.5 s); a sign change goes through zero first. 0 disables a side.
    """
    if up_time <= 0 and dn_time <= 0:
        return desired
    d_up = dt / min(up_time, 0.5) if up_time > 0 else 1.0
    d_dn = dt / min(dn_time, 0.5) if dn_time > 0 else 1.0
    zero_threshold = min(d_up, d_dn, abs(current - desired))
    mag = abs(current)
    if current * desired < 0.0 and mag > zero_threshold:
        desired = 0.0
    want = abs(desired)
    new = min(want, mag + d_up) if want > mag else max(want, mag - d_dn)
    new = min(max(new, 0.0), 1.0)
    if new <= 0.0:
        return 0.0
    if desired > 0.0:
        return new
    if desired < 0.0:
        return -new
    return new if current >= 0.0 else -new


def motor_pwm(out: float, pwm_min: int, pwm_max: int, features: Features) -> int:
    """``AP_Motors6DOF::calc_thrust_to_pwm`` of a motor output in [-1, 1], whole us."""
    if features.pwm_per_side:
        span = (pwm_max - 1500) if out > 0 else (1500 - pwm_min)
        return int(1500 + out * span)  # int16_t return: truncation toward zero
    return _constrain_int16(1500 + out * 400, pwm_min, pwm_max)
