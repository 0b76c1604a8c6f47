"""ArduSub's VECTORED_6DOF mixer (BlueROV2 Heavy) as pure functions, forward and inverse.

In MANUAL mode ArduSub is a pure mixer of six pilot inputs (ArduPilot ``libraries/AP_Motors/
AP_Motors6DOF.cpp``, ``output_armed_stabilizing_vectored_6dof``):

    rpt_i = roll * R_i + pitch * P_i + throttle * T_i          (vertical group)
    yfl_i = yaw * Y_i + forward * F_i + lateral * L_i          (horizontal group)
    out_i = clamp(rpt_i / max(1, max_j |rpt_j|) + yfl_i / max(1, max_j |yfl_j|), -1, 1)
    PWM_i = 1500 + 400 out_i   (us; MOT_PWM_MIN/MAX 1100/1900; ArduSub truncates to an integer)

with the factors (R, P, Y, T, F, L) of ``VECTORED_6DOF_FACTORS`` and every MOT_n_DIRECTION = 1.

Sign conventions (all body frame, x forward, y starboard, z down):

- Pilot inputs are in [-1, 1], ordered ``INPUT_AXES`` = (roll, pitch, yaw, throttle, forward,
  lateral), throttle centred (0 = neutral). ArduSub's meaning, which this module keeps: roll > 0
  rolls starboard down (+K), pitch > 0 pitches the nose up (+M), yaw > 0 turns the nose to
  starboard (+N), throttle > 0 ascends (-Z), forward > 0 is +X, lateral > 0 is +Y.
- What a positive motor output does is fixed by ArduPilot's own submarine model (SITL,
  ``libraries/SITL/SIM_Submarine.h``): motor i pushes along body (F_i, L_i, -T_i) and turns
  about (R_i, P_i, Y_i). Thruster direction note: compared with the thruster table of the
  vehicle file (direction e_i "for a positive command"), that is the *opposite* of e_i on all
  eight BlueROV2 Heavy motors, not only on motors 1-4 (docs/design-notes.md). The vertical motors
  5-8 have e_i = [0, 0, -1] (up) and throttle factor T = -1, and throttle > 0 means ascend: the
  output is then negative, so a positive output must push down, along -e_i; the roll and pitch
  factors agree (M5 at front starboard: R = +1 with a downward push rolls starboard down, +K;
  P = -1 lifts the nose, +M). Motors 1-4 likewise (M1 at front starboard has F = -1 while e_1
  points forward-port). With +1 on motors 5-8 throttle would dive and roll and pitch would be
  reversed. ``Mixer.sense`` holds that sign per motor, derived from the geometry
  (``ardusub_sense``, which refuses a layout no single sign fits), so the force along e_i is
  f_i = sense_i * T200(PWM_i); the bridge's ``thrusters`` mode (``sense = "ardusub"``) and the
  simulated vehicle use the same.

The T200 curve (``physics.t200``) maps PWM to thrust, positive for PWM > 1500. Motors are
asymmetric (forward 5.245 kgf, reverse 4.069 kgf at 16 V), so along e_i a BlueROV2 Heavy motor
gives [-T200 max, -T200 min] = [-51.4, +39.9] N at 16 V (``Mixer.force_limits``), not the
vehicle file's [f_min, f_max]: build the bridge's allocator with these limits.

The inverse (pilot inputs for wanted thrusts) is ``bridge.pilot_inverse``; the MANUAL_CONTROL
and RC override arithmetic is ``bridge.joystick``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from interfaces.arrays import Vec, Vec6, as_vector
from interfaces.errors import ConfigError
from physics.t200 import PWM_NEUTRAL, T200Curve

__all__ = [
    "FORWARD",
    "HORIZONTAL",
    "INPUT_AXES",
    "LATERAL",
    "PITCH",
    "PWM_MAX",
    "PWM_MIN",
    "PWM_RANGE",
    "RC_CHANNEL_AXES",
    "ROLL",
    "THROTTLE",
    "VECTORED_6DOF_FACTORS",
    "VERTICAL",
    "YAW",
    "Mixer",
    "ardusub_sense",
    "mix",
    "motor_forces",
    "motor_pwm",
]


INPUT_AXES = ("roll", "pitch", "yaw", "throttle", "forward", "lateral")
"""Order of the six pilot inputs (and of the factor columns), as in ``add_motor_raw_6dof``."""
ROLL, PITCH, YAW, THROTTLE, FORWARD, LATERAL = range(6)
VERTICAL = (ROLL, PITCH, THROTTLE)
"""Inputs mixed (and normalised) together for the vertical motors."""
HORIZONTAL = (YAW, FORWARD, LATERAL)
"""Inputs mixed (and normalised) together for the horizontal motors."""

PWM_MIN = 1100.0
PWM_MAX = 1900.0
PWM_RANGE = 400.0
"""us per unit motor output (MOT_PWM_MAX - 1500 = 1500 - MOT_PWM_MIN)."""

RC_CHANNEL_AXES = (PITCH, ROLL, THROTTLE, YAW, FORWARD, LATERAL)
"""Pilot input carried by RC channels 1..6 (ArduSub's RCMAP defaults)."""

VECTORED_6DOF_FACTORS = np.array(
    [
        # roll, pitch, yaw, throttle, forward, lateral
        [0.0, 0.0, 1.0, 0.0, -1.0, 1.0],  # M1
        [0.0, 0.0, -1.0, 0.0, -1.0, -1.0],  # M2
        [0.0, 0.0, -1.0, 0.0, 1.0, 1.0],  # M3
        [0.0, 0.0, 1.0, 0.0, 1.0, -1.0],  # M4
        [1.0, -1.0, 0.0, -1.0, 0.0, 0.0],  # M5
        [-1.0, -1.0, 0.0, -1.0, 0.0, 0.0],  # M6
        [1.0, 1.0, 0.0, -1.0, 0.0, 0.0],  # M7
        [-1.0, 1.0, 0.0, -1.0, 0.0, 0.0],  # M8
    ]
)
"""ArduSub SUB_FRAME_VECTORED_6DOF motor factors (8, 6), columns ``INPUT_AXES``."""
VECTORED_6DOF_FACTORS.setflags(write=False)

_BLUEROV2_HEAVY_SENSE = -np.ones(8)
_BLUEROV2_HEAVY_SENSE.setflags(write=False)


def ardusub_sense(factors: npt.ArrayLike, B: npt.ArrayLike) -> Vec:
    """Per motor, the sign (+1/-1) of the force along e_i that a positive ArduSub output gives.

    ArduPilot's submarine model (SITL ``SIM_Submarine.h``) has a positive output of motor i push
    along (forward_i, lateral_i, -throttle_i) and turn about (roll_i, pitch_i, yaw_i); as a wrench
    [X, Y, Z, K, M, N] that is the motor's signature. Column i of the configuration matrix B is
    the wrench of a unit force along e_i. Every component where the signature is non-zero must
    agree in sign with B's column times the sense.

    Args:
        factors: (n, 6) mixer factors, columns ``INPUT_AXES``.
        B: (6, n) configuration matrix of the same motors, in the same order.

    Raises:
        ConfigError: a motor's geometry contradicts its factors (wrong order or wrong frame).
    """
    fac = np.array(factors, dtype=np.float64)
    Bm = np.array(B, dtype=np.float64)
    if fac.ndim != 2 or fac.shape[1] != 6:
        msg = f"factors: expected shape (n, 6), got {fac.shape}"
        raise ValueError(msg)
    n = fac.shape[0]
    if Bm.shape != (6, n):
        msg = f"B: expected shape (6, {n}) to match the {n} motors of factors, got {Bm.shape}"
        raise ValueError(msg)
    signature = fac[:, [FORWARD, LATERAL, THROTTLE, ROLL, PITCH, YAW]] * [1, 1, -1, 1, 1, 1]
    sense = np.empty(n)
    tol = 1e-9 * max(1.0, float(np.abs(Bm).max()))
    for i in range(n):
        used = signature[i] != 0.0
        prod = np.sign(signature[i, used]) * Bm[used, i]
        if not used.any() or not ((prod > tol).all() or (prod < -tol).all()):
            axes = [a for a, u in zip(("X", "Y", "Z", "K", "M", "N"), used, strict=True) if u]
            msg = (f"motor {i + 1}: its ArduSub factors expect a wrench on {axes} with signs "
                   f"{np.sign(signature[i, used]).tolist()}, but its thruster's column of B is "
                   f"{np.round(Bm[:, i], 4).tolist()}: no single sense matches (wrong motor "
                   "order or frame?)")  # fmt: skip
            raise ConfigError(msg)
        sense[i] = 1.0 if prod[0] > 0 else -1.0
    return sense


class _Group(NamedTuple):
    inputs: npt.NDArray[np.intp]  # the group's pilot inputs
    motors: npt.NDArray[np.intp]  # the motors they drive
    F: npt.NDArray[np.float64]  # factors[motors][:, inputs]
    F_pinv: npt.NDArray[np.float64]
    normal: npt.NDArray[np.float64] | None  # unit n, entries 0 or +-c: n . out = 0 on the range


@dataclass(frozen=True, slots=True)
class Mixer:
    """An ArduSub 6-DOF frame: motor factors and the physical sense of each motor's output.

    Attributes:
        factors: (n, 6) factors, columns ``INPUT_AXES`` (roll, pitch, yaw, throttle, forward,
            lateral).
        sense: (n,) +1 or -1: a positive output of motor i pushes along sense_i * e_i (e_i the
            thruster's direction in the vehicle file).
    """

    factors: npt.NDArray[np.float64] = field(default_factory=lambda: VECTORED_6DOF_FACTORS)
    sense: Vec = field(default_factory=lambda: _BLUEROV2_HEAVY_SENSE)
    _groups: tuple[_Group, ...] = field(init=False, repr=False)
    _vertical: tuple[tuple[float, float, float], ...] = field(init=False, repr=False)
    _horizontal: tuple[tuple[float, float, float], ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        fac = np.array(self.factors, dtype=np.float64)
        if fac.ndim != 2 or fac.shape[1] != 6 or not np.isfinite(fac).all():
            msg = f"factors: expected a finite (n, 6) matrix, got shape {fac.shape}"
            raise ConfigError(msg)
        n = fac.shape[0]
        sense = as_vector(self.sense, n, "sense")
        if not np.isin(sense, (-1.0, 1.0)).all():
            msg = f"sense: expected +1 or -1 per motor, got {sense.tolist()}"
            raise ConfigError(msg)
        groups = []
        for inputs in (VERTICAL, HORIZONTAL):
            cols = np.array(inputs, dtype=np.intp)
            other = np.setdiff1d(np.arange(6), cols)
            motors = np.flatnonzero(np.abs(fac[:, cols]).sum(axis=1) > 0)
            if (np.abs(fac[np.ix_(motors, other)]) > 0).any():
                msg = (
                    "factors: expected every motor in one group only (vertical: roll, "
                    "pitch, throttle; horizontal: yaw, forward, lateral), as VECTORED_6DOF"
                )
                raise ConfigError(msg)
            if motors.size == 0:
                continue
            F = fac[np.ix_(motors, cols)]
            U, s, _ = np.linalg.svd(F)
            rank = int((s > 1e-9 * s.max()).sum())
            if rank < cols.size:
                msg = f"factors: the {[INPUT_AXES[c] for c in cols]} columns are dependent"
                raise ConfigError(msg)
            if motors.size - rank > 1:
                msg = (f"factors: {motors.size} motors on {rank} inputs; the inverse handles at "
                       "most one more motor than inputs per group")  # fmt: skip
                raise ConfigError(msg)
            normal = U[:, rank].copy() if motors.size > rank else None
            if normal is not None:
                mag = np.abs(normal[np.abs(normal) > 1e-12])
                if not np.allclose(mag, mag[0]):
                    msg = (
                        "factors: the inverse needs the group's reachable outputs to satisfy "
                        f"one sum of +-outputs = 0; got normal {np.round(normal, 4).tolist()}"
                    )
                    raise ConfigError(msg)
                normal = np.where(np.abs(normal) > 1e-12, np.sign(normal) * mag[0], 0.0)
            F_pinv = np.linalg.pinv(F).astype(np.float64)
            groups.append(_Group(motors=motors, inputs=cols, F=F, F_pinv=F_pinv, normal=normal))
        fac.setflags(write=False)
        sense.setflags(write=False)
        object.__setattr__(self, "factors", fac)
        object.__setattr__(self, "sense", sense)
        object.__setattr__(self, "_groups", tuple(groups))
        rows = (
            tuple((float(r[0]), float(r[1]), float(r[2])) for r in fac[:, list(cols)].tolist())
            for cols in (VERTICAL, HORIZONTAL)
        )  # per motor, plain floats for ``_mix``
        object.__setattr__(self, "_vertical", next(rows))
        object.__setattr__(self, "_horizontal", next(rows))

    @property
    def n_motors(self) -> int:
        """Number of motors n."""
        return int(self.factors.shape[0])

    @classmethod
    def vectored_6dof(cls, B: npt.ArrayLike | None = None) -> Mixer:
        """The VECTORED_6DOF frame; with B (6, 8), the sense is derived from the geometry.

        Without B it is the BlueROV2 Heavy's (-1 on all eight motors, see the module docstring).
        """
        if B is None:
            return cls()
        return cls(factors=VECTORED_6DOF_FACTORS, sense=ardusub_sense(VECTORED_6DOF_FACTORS, B))

    def force_limits(self, curve: T200Curve) -> tuple[Vec, Vec]:
        """Force limits (f_min, f_max) (n,), N along each e_i, as reached through this mixer."""
        lo = np.where(self.sense > 0, curve.f_min, -curve.f_max)
        hi = np.where(self.sense > 0, curve.f_max, -curve.f_min)
        return lo, hi


def mix(inputs: npt.ArrayLike, mixer: Mixer | None = None) -> Vec:
    """ArduSub's motor outputs (n,) in [-1, 1] for six pilot inputs in [-1, 1] (module docstring).

    Raises:
        ValueError: ``inputs`` is not six finite numbers in [-1, 1].
    """
    m = mixer if mixer is not None else _DEFAULT_MIXER
    u = _check_inputs(inputs)
    return _mix(u, m)


def motor_pwm(outputs: npt.ArrayLike, *, quantize: bool = False) -> Vec:
    """PWM (us) for motor outputs in [-1, 1]: 1500 + 400 out, within 1100..1900.

    ``quantize`` truncates to whole microseconds as ArduSub's ``calc_thrust_to_pwm`` does (its
    float-to-int16 conversion of a positive number).
    """
    out = np.clip(np.asarray(outputs, dtype=np.float64), -1.0, 1.0)
    pwm = PWM_NEUTRAL + PWM_RANGE * out
    return np.floor(pwm) if quantize else pwm


def motor_forces(outputs: npt.ArrayLike, curve: T200Curve, mixer: Mixer | None = None) -> Vec:
    """Force (n,) along each thruster's e_i, N, for motor outputs in [-1, 1] (continuous PWM)."""
    m = mixer if mixer is not None else _DEFAULT_MIXER
    out = as_vector(outputs, m.n_motors, "outputs")
    return m.sense * curve.pwm_to_force(motor_pwm(out))


# --- internals --------------------------------------------------------------------------------

_DEFAULT_MIXER = Mixer()


def _check_inputs(inputs: npt.ArrayLike) -> Vec6:
    u = as_vector(inputs, 6, "inputs")
    if (np.abs(u) > 1.0).any():
        msg = f"inputs: expected six values in [-1, 1] ({', '.join(INPUT_AXES)}), got {u.tolist()}"
        raise ValueError(msg)
    return u


def _mix(u: Vec6, m: Mixer) -> Vec:
    """ArduSub's mixer (module docstring) in plain floats: the same numbers as the matrix form
    ``factors[:, VERTICAL] @ u[VERTICAL]`` (each row's three products summed in order)."""
    roll, pitch, yaw, throttle, forward, lateral = u.tolist()
    rpt = [a * roll + b * pitch + c * throttle for a, b, c in m._vertical]
    yfl = [a * yaw + b * forward + c * lateral for a, b, c in m._horizontal]
    rpt_max = max(1.0, max(abs(v) for v in rpt))
    yfl_max = max(1.0, max(abs(v) for v in yfl))
    return np.array([min(max(a / rpt_max + b / yfl_max, -1.0), 1.0)
                     for a, b in zip(rpt, yfl, strict=True)])  # fmt: skip
