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
  about (R_i, P_i, Y_i). Compared with the thruster table of the vehicle file (direction e_i
  "for a positive command"), that is the *opposite* of e_i on all eight BlueROV2 Heavy motors:
  on motors 1-4 (e.g. M1 at front starboard has F = -1 while e_1 points forward-port) and on the
  vertical motors 5-8 too (T = -1 with e_i = [0, 0, -1] (up) means a positive output pushes
  down; only then do roll and pitch also come out right). ``Mixer.sense`` holds that sign per
  motor, derived from the geometry (``ardusub_sense``), so the force along e_i is
  f_i = sense_i * T200(PWM_i).

The T200 curve (``interfaces.t200``) maps PWM to thrust, positive for PWM > 1500. Motors are
asymmetric (forward 5.245 kgf, reverse 4.069 kgf at 16 V), so along e_i a BlueROV2 Heavy motor
gives [-T200 max, -T200 min] = [-51.4, +39.9] N at 16 V (``Mixer.force_limits``), not the
vehicle file's [f_min, f_max]: build the bridge's allocator with these limits.

The mixer has 6 inputs for 8 motors: per group 3 inputs drive 4 motors, so only thrusts in the
mixer's range are reachable (for VECTORED_6DOF, out_1 + out_2 + out_3 + out_4 = 0 and
out_5 - out_6 - out_7 + out_8 = 0). ``pilot_inputs_for_thrusts`` finds the inputs whose thrusts
are closest (least squares, N) to any requested ones and reports the residual. Those two missing
output patterns are, force for force, the null space of the Heavy's B (they make no wrench), so
``realizable_forces`` first moves allocated forces along it to a reachable set with the same
wrench; the bridge's chain is allocate -> realizable_forces -> pilot_inputs_for_thrusts.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from interfaces.arrays import Vec, Vec6, as_matrix, as_vector
from interfaces.errors import ConfigError
from interfaces.t200 import PWM_NEUTRAL, T200Curve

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
    "ManualControl",
    "Mixer",
    "PilotSolution",
    "ardusub_sense",
    "inputs_from_manual_control",
    "inputs_from_rc_override",
    "manual_control_from_inputs",
    "mix",
    "motor_forces",
    "motor_pwm",
    "pilot_inputs_for_thrusts",
    "rc_override_from_inputs",
    "realizable_forces",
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
                msg = ("factors: expected every motor in one group only (vertical: roll, "
                       "pitch, throttle; horizontal: yaw, forward, lateral), as VECTORED_6DOF")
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
                    msg = ("factors: the inverse needs the group's reachable outputs to satisfy "
                           f"one sum of +-outputs = 0; got normal {np.round(normal, 4).tolist()}")
                    raise ConfigError(msg)
                normal = np.where(np.abs(normal) > 1e-12, np.sign(normal) * mag[0], 0.0)
            F_pinv = np.linalg.pinv(F).astype(np.float64)
            groups.append(_Group(motors=motors, inputs=cols, F=F, F_pinv=F_pinv, normal=normal))
        fac.setflags(write=False)
        sense.setflags(write=False)
        object.__setattr__(self, "factors", fac)
        object.__setattr__(self, "sense", sense)
        object.__setattr__(self, "_groups", tuple(groups))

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


@dataclass(frozen=True, slots=True)
class PilotSolution:
    """Pilot inputs that best reproduce requested thrusts through mixer and T200 curve.

    Attributes:
        inputs: (6,) in [-1, 1], ``INPUT_AXES`` order; mixing them needs no normalisation.
        outputs: (n,) motor outputs ArduSub computes from ``inputs``.
        pwm: (n,) PWM, us (continuous; ArduSub truncates to whole us).
        forces: (n,) forces they give along each e_i, N.
        residual: f_desired - forces (n,), N.
    """

    inputs: Vec6
    outputs: Vec
    pwm: Vec
    forces: Vec
    residual: Vec

    @property
    def residual_norm(self) -> float:
        """||residual||_2, N."""
        return float(np.linalg.norm(self.residual))


def pilot_inputs_for_thrusts(
    f_desired: npt.ArrayLike, curve: T200Curve, *, mixer: Mixer | None = None
) -> PilotSolution:
    """Six pilot inputs whose thrusts (mixer + T200 curve) are closest to ``f_desired``.

    Minimises ||f(inputs) - f_desired||_2 (N, along each e_i) over inputs in [-1, 1]. The mixer
    separates into its vertical and horizontal groups; in each, motor outputs o are reachable iff
    normal . o = 0 and |o| <= 1 (the inputs are then F+ o, and mixing them needs no
    normalisation). Thrusts reachable as asked (e.g. from ``realizable_forces``) are met
    directly. Otherwise the cost sum_i (T200(o_i) - w_i)^2 is separable but not convex (the
    curve's slope varies and the dead band is flat), so: its global minimum on a 4 us grid by
    dynamic programming over the single sum constraint, then the exact minimum of the cell around
    it (each motor on a fixed piece of the curve: a linear least squares with one equality, in
    closed form), moving to a neighbouring cell while that lowers the cost. A motor asked for 0 N
    stays in the dead band, as near 1500 us as the others allow; thrusts beyond a motor's range
    cost what they miss by. Pure; about 0.3 ms when reachable, 2 ms otherwise.

    Args:
        f_desired: (n,) forces along each thruster's e_i, N (e.g. ``allocate(...).forces``).
        curve: the T200 curve at the supply voltage.
        mixer: the frame (default: VECTORED_6DOF with the BlueROV2 Heavy sense).

    Raises:
        ValueError: ``f_desired`` is not n finite numbers.
    """
    m = mixer if mixer is not None else _DEFAULT_MIXER
    f = as_vector(f_desired, m.n_motors, "f_desired")
    table = _Table.of(curve)
    out = np.zeros(m.n_motors)
    u = np.zeros(6)
    for grp in m._groups:
        w = m.sense[grp.motors] * f[grp.motors]  # T200 thrust (its own sense) each motor must give
        o = _centre_dead_band(_best_outputs(w, grp.normal, table), w, grp.normal, table)
        out[grp.motors] = o
        u[grp.inputs] = np.clip(grp.F_pinv @ o, -1.0, 1.0)
    outputs = _mix(u, m)
    pwm = motor_pwm(outputs)
    forces = m.sense * curve.pwm_to_force(pwm)
    res = f - forces
    for a in (u, outputs, pwm, forces, res):
        a.setflags(write=False)
    return PilotSolution(inputs=u, outputs=outputs, pwm=pwm, forces=forces, residual=res)


def realizable_forces(
    f: npt.ArrayLike, curve: T200Curve, B: npt.ArrayLike, *, mixer: Mixer | None = None
) -> Vec:
    """Forces with the same wrench B f that the mixer can produce exactly, limits permitting.

    The T200's thrust is far from linear in PWM (and stronger forward than in reverse), so a
    force pattern in the row space of B (e.g. B+ tau) is generally *not* one the linear mixer
    can make: through ``pilot_inputs_for_thrusts`` alone it misses by some 10 % of |f|. But each
    group's unreachable output pattern (its normal n) is, through the motor senses, the force
    pattern d = sense * n on its motors, and for VECTORED_6DOF on the BlueROV2 Heavy B d = 0
    (equal forces on the four horizontal thrusters, or + - - + on the vertical ones, cancel).
    So f + z d has the same wrench for any z, and as the T200 thrusts w = sense * f move by z n,
    n . o(z) rises monotonically: the z with n . o(z) = 0 (found exactly on the piecewise-linear
    curve) makes the forces reachable. When that z would take a motor beyond its range, z stops
    at the range's end and ``pilot_inputs_for_thrusts`` handles the rest in least squares.

    Args:
        f: (n,) forces along each e_i, N (e.g. ``allocate(...).forces``).
        curve: the T200 curve at the supply voltage.
        B: (6, n) configuration matrix, to check that the shifts change no wrench.
        mixer: the frame (default: VECTORED_6DOF with the BlueROV2 Heavy sense).

    Raises:
        ValueError: f or B of the wrong shape, or a group's missing pattern is not in the null
            space of B (the shift would change the wrench).
    """
    m = mixer if mixer is not None else _DEFAULT_MIXER
    n = m.n_motors
    fv = as_vector(f, n, "f")
    Bm = as_matrix(B, (6, n), "B")
    table = _Table.of(curve)
    out = fv.copy()
    for grp in m._groups:
        if grp.normal is None:
            continue
        d = np.zeros(n)
        d[grp.motors] = m.sense[grp.motors] * grp.normal
        leak = float(np.linalg.norm(Bm @ d))
        if leak > 1e-9 * max(1.0, float(np.abs(Bm).max())):
            msg = (f"B: the mixer's missing pattern on motors {(grp.motors + 1).tolist()} gives "
                   f"the wrench {np.round(Bm @ d, 6).tolist()}, not 0: shifting along it would "
                   "change the wrench (wrong motor order or geometry?)")  # fmt: skip
            raise ValueError(msg)
        w = m.sense[grp.motors] * fv[grp.motors]  # T200 thrusts; they move by z * normal
        out[grp.motors] = fv[grp.motors] + _balance(w, grp.normal, table) * d[grp.motors]
    out.setflags(write=False)
    return out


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


# --- internals --------------------------------------------------------------------------------

_DEFAULT_MIXER = Mixer()
_HOPS = 32
_STARTS = 3
"""Grid solutions (distinct basins) the local search starts from."""
_START_MARGIN = 1.02
"""Other basins are refined when their grid cost is within 2 % (+1 N^2) of the best's."""
_STEPS = (-2, -1, 1, 2)
"""Pieces one motor may move by in one step of the local search (two crosses short pieces)."""
"""Cell moves of the local search (a handful are typical)."""
_GRID = 201
"""Grid points of motor output over [-1, 1] for the global search (4 us of PWM apart)."""


def _check_inputs(inputs: npt.ArrayLike) -> Vec6:
    u = as_vector(inputs, 6, "inputs")
    if (np.abs(u) > 1.0).any():
        msg = f"inputs: expected six values in [-1, 1] ({', '.join(INPUT_AXES)}), got {u.tolist()}"
        raise ValueError(msg)
    return u


def _mix(u: Vec6, m: Mixer) -> Vec:
    rpt = m.factors[:, list(VERTICAL)] @ u[list(VERTICAL)]
    yfl = m.factors[:, list(HORIZONTAL)] @ u[list(HORIZONTAL)]
    rpt_max = max(1.0, float(np.abs(rpt).max()))
    yfl_max = max(1.0, float(np.abs(yfl).max()))
    return np.clip(rpt / rpt_max + yfl / yfl_max, -1.0, 1.0)


@dataclass(frozen=True, slots=True)
class _Table:
    """The T200 curve against motor output o = (PWM - 1500) / 400, strictly monotone pieces."""

    o: Vec  # breakpoints in output units, increasing, from -1 to 1
    t: Vec  # thrust at them, N (T200 sense)
    db: tuple[float, float]  # dead band in output units

    @staticmethod
    def of(curve: T200Curve) -> _Table:
        o = (curve.pwm - PWM_NEUTRAL) / PWM_RANGE
        lo, hi = ((e - PWM_NEUTRAL) / PWM_RANGE for e in curve.deadband)
        return _Table(o=o, t=curve.force.copy(), db=(lo, hi))

    def thrust(self, o: Vec) -> Vec:
        return np.interp(o, self.o, self.t)

    def target(self, w: Vec) -> tuple[Vec, Vec]:
        """Interval [a, b] of outputs giving thrust w (clipped to the curve's range)."""
        w = np.clip(w, self.t[0], self.t[-1])
        a = np.empty_like(w)
        zero = np.flatnonzero(self.t == 0.0)
        neg_t, neg_o = self.t[: zero[0] + 1], self.o[: zero[0] + 1]
        pos_t, pos_o = self.t[zero[-1] :], self.o[zero[-1] :]
        a[w < 0] = np.interp(w[w < 0], neg_t, neg_o)
        a[w > 0] = np.interp(w[w > 0], pos_t, pos_o)
        a[w == 0] = self.db[0]
        b = a.copy()
        b[w == 0] = self.db[1]
        return a, b

    def segment(self, o: Vec) -> npt.NDArray[np.intp]:
        """Index k of the piece [o_k, o_k+1] holding each o (the upper one at a breakpoint)."""
        return np.clip(np.searchsorted(self.o, o, side="right") - 1, 0, self.o.size - 2)


def _project(
    c: Vec, a: Vec, b: Vec, normal: Vec, lo: Vec, hi: Vec, rhs: float = 0.0
) -> Vec:
    """argmin sum_i c_i dist(o_i, [a_i, b_i])^2  s.t.  normal . o = rhs,  lo <= o <= hi  (c > 0).

    Row-wise for (C, m) arrays (C problems at once) or one (m,) problem. Lagrange, one
    multiplier mu: o_i(mu) = clip(b_i + mu n_i / c_i) when mu n_i > 0, clip(a_i + mu n_i / c_i)
    when mu n_i < 0, anywhere in clip([a_i, b_i]) at mu = 0; phi(mu) = n . o(mu) is piecewise
    linear and non-decreasing, so its root is exact by linear interpolation between consecutive
    breakpoints. Where the box misses the plane: the box point nearest to it along o(mu).
    """
    single = np.ndim(a) == 1
    c, a, b, lo, hi = (np.atleast_2d(np.asarray(x, dtype=np.float64)) for x in (c, a, b, lo, hi))
    c, a, b, lo, hi = np.broadcast_arrays(c, a, b, lo, hi)
    n = normal
    lo_end = np.where(n > 0, a, b)  # the end where n_i o_i is smallest
    hi_end = np.where(n > 0, b, a)
    lo_c, hi_c = np.clip(lo_end, lo, hi), np.clip(hi_end, lo, hi)
    phi_lo = lo_c @ n - rhs
    phi_hi = hi_c @ n - rhs
    # mu = 0 (0 in [phi_lo, phi_hi]): from the intervals' middles, slide all proportionally.
    mid = 0.5 * (lo_c + hi_c)
    phi_mid = mid @ n - rhs
    down = phi_mid > 0.0
    gap = np.where(down, phi_mid - phi_lo, phi_hi - phi_mid)
    theta = np.clip(np.divide(np.abs(phi_mid), gap, out=np.zeros_like(gap), where=gap > 0),
                    0.0, 1.0)  # fmt: skip
    out = mid + theta[:, None] * (np.where(down[:, None], lo_c, hi_c) - mid)
    rows = np.flatnonzero((phi_hi < 0.0) | (phi_lo > 0.0))
    if rows.size:
        sign = np.where(phi_hi[rows] < 0.0, 1.0, -1.0)[:, None]  # direction of mu
        start = np.where(sign > 0, hi_end[rows], lo_end[rows])
        slope = n / c[rows]  # d o_i / d mu before clipping
        with np.errstate(divide="ignore", invalid="ignore"):
            bps = np.concatenate([(lo[rows] - start) / slope, (hi[rows] - start) / slope], axis=1)
        amag = np.where(np.isfinite(bps) & (sign * bps > 0.0), np.abs(bps), 0.0)
        mus = sign * np.concatenate([np.zeros((rows.size, 1)), np.sort(amag, axis=1)], axis=1)
        outs = np.clip(start[:, None, :] + mus[:, :, None] * slope[:, None, :],
                       lo[rows][:, None, :], hi[rows][:, None, :])  # fmt: skip
        phi = sign * (outs @ n - rhs)  # non-decreasing along each row of mus
        past = phi >= 0.0
        k = np.where(past.any(axis=1), np.argmax(past, axis=1), mus.shape[1] - 1)
        k = np.maximum(k, 1)
        r = np.arange(rows.size)
        p0, p1 = phi[r, k - 1], phi[r, k]
        m0, m1 = mus[r, k - 1], mus[r, k]
        dp = p1 - p0
        frac = np.clip(np.divide(-p0, dp, out=np.ones_like(dp), where=dp > 0), 0.0, 1.0)
        mu = np.where(p0 >= 0.0, m0, m0 + frac * (m1 - m0))
        out[rows] = np.clip(start + mu[:, None] * slope, lo[rows], hi[rows])
    result: Vec = out[0] if single else out
    return result


def _best_outputs(w: Vec, normal: Vec | None, table: _Table) -> Vec:
    """Reachable outputs (normal . o = 0, |o| <= 1) minimising sum_i (T200(o_i) - w_i)^2.

    The cost is separable and the constraint a single sum, so its global minimum over a grid of
    outputs (step ``2 / (_GRID - 1)``, 4 us of PWM, which holds every breakpoint of the 16 V
    table) is found exactly by dynamic programming (min-plus convolutions of the per-motor cost
    tables). Then the exact optimum nearby: with each motor's curve piece fixed the thrust is
    linear, T(o) = t_k + beta_k (o - o_k), and the least squares over the plane and the pieces'
    ends is a weighted projection (``_project``); the cells touching the point, those one or two
    pieces away for one motor and those where two motors with the same normal entry trade pieces are
    solved together, and the search moves to the best while that lowers the cost. Targets
    reachable as they are skip all that.
    """
    a, b = table.target(w)
    if normal is None:
        return np.clip(0.5 * (a + b), -1.0, 1.0)
    ends = np.stack([a * normal, b * normal])
    in_range = bool(((w >= table.t[0]) & (w <= table.t[-1])).all())
    if in_range and ends.min(axis=0).sum() <= 1e-12 and ends.max(axis=0).sum() >= -1e-12:
        # Reachable as asked (e.g. after realizable_forces): every motor on its target.
        ones = np.ones_like(w)
        return _project(ones, a, b, normal, np.full_like(w, -1.0), ones)
    starts = _grid_optimum(w, normal, table)
    grid_costs = [_cost(o, w, table) for o in starts]
    best_o, best_cost = np.zeros_like(w), np.inf
    for start, c0 in zip(starts, grid_costs, strict=True):
        if c0 > _START_MARGIN * grid_costs[0] + 1.0:
            continue  # a basin that far behind on the grid will not win off it
        o, cost = _cell_search(start, w, normal, table)
        if cost < best_cost:
            best_o, best_cost = o, cost
    return best_o


def _cell_search(o: Vec, w: Vec, normal: Vec, table: _Table) -> tuple[Vec, float]:
    """Local search over the curve's cells from o (see ``_best_outputs``); returns o and cost."""
    cost = _cost(o, w, table)
    last = table.o.size - 2  # index of the last piece
    k = table.segment(o)
    for _ in range(_HOPS):
        # Every cell touching o (a motor on an inner breakpoint may take either piece), and the
        # cells one or two pieces up or down for a single motor; move to the best improving one.
        j = np.argmin(np.abs(table.o[None, :] - o[:, None]), axis=1)
        on_bp = (np.abs(table.o[j] - o) <= 1e-9) & (j > 0) & (j <= last)
        options = [(int(j[i]) - 1, int(j[i])) if on_bp[i] else (int(k[i]),) for i in range(o.size)]
        cells = set(itertools.product(*options))
        for i in range(o.size):
            for kk in (int(k[i]) + step for step in _STEPS):
                if 0 <= kk <= last:
                    cells.add((*(int(x) for x in k[:i]), kk, *(int(x) for x in k[i + 1 :])))
        # Two motors with the same normal entry may trade outputs (the sum is kept): the cost is
        # not convex, and such a swap can reach a better basin no single step does.
        for i, jj in itertools.combinations(range(o.size), 2):
            if normal[i] == normal[jj] != 0.0 and k[i] != k[jj]:
                k_sw = k.copy()
                k_sw[i], k_sw[jj] = k[jj], k[i]
                cells.add(tuple(int(x) for x in k_sw))
        K = np.array(sorted(cells), dtype=np.intp)
        outs = _solve_pieces(K, w, normal, table)
        r = table.thrust(outs) - w
        costs = np.where(np.abs(outs @ normal) <= 1e-12, (r * r).sum(axis=1), np.inf)  # on plane?
        i_best = int(np.argmin(costs))
        if not costs[i_best] < cost - 1e-12 * max(1.0, cost):
            break
        cost, k, o = float(costs[i_best]), K[i_best], outs[i_best]
    return o, cost


def _centre_dead_band(o: Vec, w: Vec, normal: Vec | None, table: _Table) -> Vec:
    """Motors asked for 0 N sit anywhere in the dead band at no cost: move them towards 1500 us.

    Keeps normal . o (so reachability) and every other output; the ones in question take the
    point of their dead band nearest neutral that keeps their share of the sum.
    """
    idle = (w == 0.0) & (o >= table.db[0] - 1e-12) & (o <= table.db[1] + 1e-12)
    if not idle.any():
        return o
    out = o.copy()
    if normal is None:
        out[idle] = np.clip(0.0, table.db[0], table.db[1])
        return out
    n = normal[idle]
    lo = np.full(n.size, table.db[0])
    hi = np.full(n.size, table.db[1])
    out[idle] = _project(np.ones(n.size), np.zeros(n.size), np.zeros(n.size), n, lo, hi,
                         rhs=float(n @ o[idle]))  # fmt: skip
    return out


def _solve_pieces(k: npt.NDArray[np.intp], w: Vec, normal: Vec, table: _Table) -> Vec:
    """Exact least squares with motor i's output on curve piece k_i (its ends as bounds).

    ``k`` (m,) for one cell or (C, m) for C cells at once; returns outputs of the same shape.
    """
    o0, o1 = table.o[k], table.o[k + 1]
    t0, t1 = table.t[k], table.t[k + 1]
    beta = (t1 - t0) / (o1 - o0)
    flat = beta == 0.0  # the dead band: every point of the piece costs the same
    safe = np.where(flat, 1.0, beta)
    tgt = o0 + (w - t0) / safe
    a = np.where(flat, o0, tgt)
    b = np.where(flat, o1, tgt)
    return _project(np.where(flat, 1.0, beta * beta), a, b, normal, o0, o1)


def _grid_optimum(w: Vec, normal: Vec, table: _Table) -> npt.NDArray[np.float64]:
    """Exact minimiser of sum_i (T200(o_i) - w_i)^2 over o on the grid with normal . o = 0.

    Returns (S, m): the minimiser first, then up to ``_STARTS - 1`` grid points of other basins
    (local minima over how the sum splits between the two halves of the motors).

    Requires the non-zero entries of ``normal`` to share one magnitude (checked by ``Mixer``);
    with y_i = sign(n_i) o_i the constraint is sum y_i = 0 over the constrained motors.
    """
    ys = np.linspace(-1.0, 1.0, _GRID)
    sgn = np.sign(np.where(np.abs(normal) > 1e-12, normal, 0.0))
    o = np.zeros_like(w)
    free = sgn == 0.0
    for i in np.flatnonzero(free):  # unconstrained motors: each at its own best grid point
        o[i] = ys[int(np.argmin((table.thrust(ys) - w[i]) ** 2))]
    idx = np.flatnonzero(~free)
    costs = [(table.thrust(sgn[i] * ys) - w[i]) ** 2 for i in idx]
    # Split the motors in two halves, convolve each, then meet at sum y = 0.
    half = [costs[: len(costs) // 2], costs[len(costs) // 2 :]]
    tabs: list[tuple[Vec, list[npt.NDArray[np.intp]]]] = []
    for part in half:
        acc, picks = part[0], []
        for c in part[1:]:
            acc, arg = _min_plus(acc, c)
            picks.append(arg)
        tabs.append((acc, picks))
    (acc_a, picks_a), (acc_b, picks_b) = tabs
    # Index sums: sum_j (index_j) = (len(idx)) (G - 1) / 2 puts sum y at 0.
    target = idx.size * (_GRID - 1) // 2
    ja = np.arange(acc_a.size)
    jb = target - ja
    ok = (jb >= 0) & (jb < acc_b.size)
    tot = np.where(ok, acc_a + acc_b[np.clip(jb, 0, acc_b.size - 1)], np.inf)
    # The best split, and the next-best local minima over the split (other basins).
    inner = (tot[1:-1] <= tot[:-2]) & (tot[1:-1] <= tot[2:]) & np.isfinite(tot[1:-1])
    minima = np.concatenate([[int(np.argmin(tot))], np.flatnonzero(inner) + 1])
    minima = minima[np.argsort(tot[minima], kind="stable")]
    starts = []
    for ka in dict.fromkeys(int(x) for x in minima[: _STARTS + 1]):
        js = _backtrack(ka, picks_a) + _backtrack(target - ka, picks_b)
        o_k = o.copy()
        o_k[idx] = sgn[idx] * ys[js]
        starts.append(o_k)
    return np.array(starts[:_STARTS])


def _backtrack(k: int, picks: list[npt.NDArray[np.intp]]) -> list[int]:
    """Per-table indices (first table first) summing to k, from ``_min_plus``'s argmins."""
    js = [0] * (len(picks) + 1)
    for m in range(len(picks), 0, -1):
        j = int(picks[m - 1][k])
        js[m] = j
        k -= j
    js[0] = k
    return js


def _min_plus(a: Vec, b: Vec) -> tuple[Vec, npt.NDArray[np.intp]]:
    """c[k] = min_j a[k - j] + b[j] (k = 0 .. len(a) + len(b) - 2) and the minimising j."""
    nb = b.size
    pad = np.full(nb - 1, np.inf)
    ap = np.concatenate([pad, a, pad])
    # windows[k, j] = ap[k + j] = a[k + j - (nb - 1)]; flip j so column j pairs a[k - j] with b[j].
    win = np.lib.stride_tricks.sliding_window_view(ap, nb)[:, ::-1]
    tot = win + b[None, :]
    arg = np.argmin(tot, axis=1)
    return tot[np.arange(tot.shape[0]), arg], arg


def _balance(w: Vec, n: Vec, table: _Table) -> float:
    """z with n . o(w + z n) = 0, o(.) the outputs giving each thrust (exact; see caller).

    g(z) = n . o(w + z n) is non-decreasing and piecewise linear between the z where a motor's
    thrust crosses a table entry, jumping where one crosses 0 (its output may then be anywhere
    in the dead band). z is kept where every thrust stays within the curve's range.
    """
    t_lo, t_hi = float(table.t[0]), float(table.t[-1])
    act = n != 0.0
    ends = np.stack([(t_lo - w[act]) / n[act], (t_hi - w[act]) / n[act]])
    z_lo, z_hi = float(ends.min(axis=0).max()), float(ends.max(axis=0).min())
    if z_lo > z_hi:  # a target is already beyond the curve's range: no shift helps all of them
        return 0.0
    z = (table.t[None, :] - w[act, None]) / n[act, None]
    z = np.unique(np.concatenate([[z_lo, z_hi, 0.0], z.ravel()]))
    z = z[(z >= z_lo) & (z <= z_hi)]
    W = w[None, :] + z[:, None] * n[None, :]
    a, b = table.target(W.ravel())
    na, nb = (a.reshape(W.shape) * n), (b.reshape(W.shape) * n)
    g_lo = np.minimum(na, nb).sum(axis=1)  # left limit of g at each z
    g_hi = np.maximum(na, nb).sum(axis=1)  # right limit
    hit = np.flatnonzero((g_lo <= 0.0) & (g_hi >= 0.0))
    if hit.size:
        return float(z[hit[0]])
    if g_lo[0] > 0.0:
        return z_lo
    if g_hi[-1] < 0.0:
        return z_hi
    k = int(np.flatnonzero(g_hi < 0.0)[-1])  # root between z[k] (right limit) and z[k + 1]
    g0, g1 = g_hi[k], g_lo[k + 1]
    return float(z[k] + (0.0 - g0) * (z[k + 1] - z[k]) / (g1 - g0))


def _cost(o: Vec, w: Vec, table: _Table) -> float:
    r = table.thrust(o) - w
    return float(r @ r)
