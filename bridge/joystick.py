"""ArduSub's joystick arithmetic (``ArduSub/joystick.cpp``): MANUAL_CONTROL and RC override
values <-> the pilot inputs and RC channels, written once for the bridge's mappers and tests."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from numba import njit

from bridge.ardusub import (
    FORWARD,
    LATERAL,
    PITCH,
    PWM_MAX,
    PWM_MIN,
    PWM_RANGE,
    RC_CHANNEL_AXES,
    ROLL,
    THROTTLE,
    YAW,
    _check_inputs,
)
from interfaces.arrays import Vec, Vec6, as_vector
from physics.t200 import PWM_NEUTRAL

__all__ = [
    "ManualControl",
    "channel_offsets",
    "inputs_from_manual_control",
    "inputs_from_rc_override",
    "joystick_channel",
    "manual_control_fields",
    "manual_control_from_inputs",
    "rc_override_from_inputs",
    "reach_channel",
]


class ManualControl(NamedTuple):
    """MAVLink MANUAL_CONTROL axes as ArduSub reads them: x forward, y lateral, z throttle, r yaw.

    x, y, r in -1000..1000; z in 0..1000 with 500 neutral.
    """

    x: int
    y: int
    z: int
    r: int


def manual_control_from_inputs(inputs: npt.ArrayLike, *, gain: float = 1.0) -> ManualControl:
    """MANUAL_CONTROL axes that make ArduSub see the pilot inputs (forward, lateral, throttle, yaw).

    ArduSub (``joystick.cpp``) turns x, y, r into PWM 1500 + 0.4 gain v and z into
    1500 + 0.8 gain (z - 500), gain being the joystick gain (JS_GAIN_DEFAULT, 0.5 by default:
    set it to 1 or pass the vehicle's value). Roll and pitch are not carried by x, y, z, r (they
    are trims there): send them by RC override.

    Raises:
        ValueError: inputs not six numbers in [-1, 1], non-zero roll or pitch, or gain not in
            (0, 1].
    """
    u = _check_inputs(inputs)
    if not 0.0 < gain <= 1.0:
        msg = f"gain: expected 0 < gain <= 1, got {gain!r}"
        raise ValueError(msg)
    if u[ROLL] != 0.0 or u[PITCH] != 0.0:
        msg = (f"inputs: MANUAL_CONTROL carries no roll or pitch; expected them 0, got roll "
               f"{u[ROLL]!r}, pitch {u[PITCH]!r} (use rc_override_from_inputs)")  # fmt: skip
        raise ValueError(msg)

    def axis(v: float) -> int:
        return int(np.clip(round(1000.0 * v / gain), -1000, 1000))

    z = int(np.clip(round(500.0 + 500.0 * u[THROTTLE] / gain), 0, 1000))
    return ManualControl(x=axis(u[FORWARD]), y=axis(u[LATERAL]), z=z, r=axis(u[YAW]))


def inputs_from_manual_control(mc: ManualControl, *, gain: float = 1.0) -> Vec6:
    """The pilot inputs (6,) ArduSub derives from MANUAL_CONTROL axes (roll, pitch 0)."""
    if not 0.0 < gain <= 1.0:
        msg = f"gain: expected 0 < gain <= 1, got {gain!r}"
        raise ValueError(msg)
    u = np.zeros(6)
    u[FORWARD] = np.clip(gain * np.clip(mc.x, -1000, 1000) / 1000.0, -1.0, 1.0)
    u[LATERAL] = np.clip(gain * np.clip(mc.y, -1000, 1000) / 1000.0, -1.0, 1.0)
    u[YAW] = np.clip(gain * np.clip(mc.r, -1000, 1000) / 1000.0, -1.0, 1.0)
    u[THROTTLE] = np.clip(gain * (np.clip(mc.z, 0, 1000) - 500.0) / 500.0, -1.0, 1.0)
    return u


def rc_override_from_inputs(inputs: npt.ArrayLike) -> tuple[int, int, int, int, int, int]:
    """RC_CHANNELS_OVERRIDE PWM (us) for channels 1..6 (pitch, roll, throttle, yaw, forward,
    lateral): round(1500 + 400 u), within 1100..1900.

    Raises:
        ValueError: inputs not six finite numbers in [-1, 1].
    """
    u = _check_inputs(inputs)
    pwm = [int(np.clip(round(PWM_NEUTRAL + PWM_RANGE * u[a]), PWM_MIN, PWM_MAX))
           for a in RC_CHANNEL_AXES]  # fmt: skip
    return (pwm[0], pwm[1], pwm[2], pwm[3], pwm[4], pwm[5])


def inputs_from_rc_override(channels: npt.ArrayLike) -> Vec6:
    """Pilot inputs (6,) ``INPUT_AXES`` order from RC channels 1..6 PWM (us), clamped to [-1, 1]."""
    ch = as_vector(channels, 6, "channels")
    u = np.empty(6)
    u[list(RC_CHANNEL_AXES)] = np.clip((ch - PWM_NEUTRAL) / PWM_RANGE, -1.0, 1.0)
    return u


@njit(cache=True)
def joystick_channel(v: float, scale: float, base: float) -> float:
    """ArduSub's channel (us) for a joystick value v: int(v scale + base) within 1100..1900."""
    return min(max(float(math.trunc(v * scale + base)), 1100.0), 1900.0)


@njit(cache=True)
def reach_channel(target: float, scale: float, base: float, lo: float, hi: float) -> float:
    """The smallest integer v in [lo, hi] with int(v scale + base) >= target (us)."""
    v = min(max(float(math.ceil((target - base) / scale - 1e-9)), lo), hi)
    if joystick_channel(v, scale, base) < target and v < hi:  # float rounding at a step
        v += 1.0
    return v


@njit(cache=True)
def channel_offsets(u: Vec6, yaw_scale: float, d: Vec6) -> None:
    """Channel - 1500 (us) per pilot input u (6, in [-1, 1]) into ``d``: rint(400 u), yaw
    divided by MANUAL's ACRO_YAW_P / 4.5 (``yaw_scale``), within -400..400."""
    for a in range(6):
        v = u[a] / yaw_scale if a == YAW else u[a]
        d[a] = min(max(float(np.rint(PWM_RANGE * v)), -PWM_RANGE), PWM_RANGE)


@njit(cache=True)
def manual_control_fields(d: Vec6, gain: float, throttle_gain: float, out: Vec) -> None:
    """MANUAL_CONTROL x, y, z, r that land ArduSub's channels on 1500 + ``d`` (us, input order),
    and the channels they give (joystick.cpp), into ``out`` (10,): x, y, z, r, then the six
    channels in input order (pitch and roll as asked: they do not ride on x, y, z, r).

    ArduSub: channel = int(1500 + 0.4 g v) for v = x, y, r and int(0.8 g j z + int(1500 - 400 g j))
    for the throttle (g the joystick gain, j JS_THR_GAIN), truncated to whole us; the smallest v
    that truncates onto the target is sent.
    """
    s = 0.4 * gain
    out[0] = reach_channel(d[FORWARD] + PWM_NEUTRAL, s, PWM_NEUTRAL, -1000.0, 1000.0)
    out[1] = reach_channel(d[LATERAL] + PWM_NEUTRAL, s, PWM_NEUTRAL, -1000.0, 1000.0)
    out[3] = reach_channel(d[YAW] + PWM_NEUTRAL, s, PWM_NEUTRAL, -1000.0, 1000.0)
    ts = 0.8 * gain * throttle_gain  # throttleScale
    base = float(int(PWM_NEUTRAL - 500.0 * ts))  # throttleBase, an int16 in ArduSub
    out[2] = reach_channel(d[THROTTLE] + PWM_NEUTRAL, ts, base, 0.0, 1000.0)
    out[4 + FORWARD] = joystick_channel(out[0], s, PWM_NEUTRAL)
    out[4 + LATERAL] = joystick_channel(out[1], s, PWM_NEUTRAL)
    out[4 + YAW] = joystick_channel(out[3], s, PWM_NEUTRAL)
    out[4 + THROTTLE] = joystick_channel(out[2], ts, base)
    out[4 + PITCH] = d[PITCH] + PWM_NEUTRAL
    out[4 + ROLL] = d[ROLL] + PWM_NEUTRAL
