"""Scenario files: what a run does (initial state, setpoint schedule, current, mismatch, mode).

A scenario is TOML; see ``physics/scenarios/pitch90.toml`` for an annotated example. Names of the
built-in scenarios resolve to that folder, so ``hil run pitch90`` works from anywhere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from interfaces.arrays import Vec
from interfaces.errors import ConfigError, load_toml
from interfaces.ros2 import Ros2Spec, ros2_from_dict
from interfaces.validation import MAX_DURATION_S, MAX_RATE_HZ, MAX_WAIT_S
from physics.actuation import ActuationSpec, actuation_from_dict
from physics.link import QUANTITIES, LinkSpec, SensorSpec, link_from_dict, sensors_from_dict
from physics.quaternion import check_unit_quaternion, quat_from_euler

__all__ = [
    "MAX_ANGLE_DEG",
    "MAX_POSITION_M",
    "MAX_STEPS",
    "Mode",
    "Scenario",
    "SetpointStep",
    "builtin_scenarios",
    "check_steps",
    "due_steps",
    "is_due",
    "load_scenario",
    "scenario_path",
]

MAX_STEPS = 10_000_000
"""The most control periods (duration x rate) a run may have. What a run keeps per period grows
with it: `hil sim` allocates its whole time series at start (about 360 bytes a period: 3.6 GB
here), `hil run` keeps every state it sees (112 bytes: 1.1 GB). That is 24 h at up to 115 Hz,
or 2.8 h at 1 kHz."""
MAX_POSITION_M = 1.0e4
"""Largest |position| of a pose in a scenario, m: dp-service rejects a state farther from the
NED origin (``dp_service.loop.LoopSettings.max_position_m``)."""
MAX_SPEED = 20.0
"""Largest |linear| and |angular| initial velocity (m/s, rad/s) and |current| (m/s): dp-service
rejects a state moving faster (``LoopSettings.max_speed``, ``max_rate``)."""
MAX_ANGLE_DEG = 360.0
"""Largest |angle| of an rpy_deg entry, deg: beyond it a float's rounding makes the angle
meaningless long before it overflows (1e308 deg is finite)."""

_TOP_KEYS = frozenset({"name", "description", "duration", "mode", "rate_hz", "plant_step",
                       "vehicle", "controller", "current", "wrench_timeout", "initial",
                       "setpoints", "criteria", "seed", "link", "sensors",
                       "actuation", "ros2"})  # fmt: skip
_POSE_KEYS = frozenset({"position", "quaternion", "rpy_deg"})
_CRITERIA_KEYS = frozenset({"attitude_deg", "position_m"})


def check_steps(duration: float, rate_hz: float, where: str) -> None:
    """ConfigError naming ``where`` if ``duration`` s at ``rate_hz`` is more than MAX_STEPS
    periods."""
    steps = round(duration * rate_hz)
    if steps > MAX_STEPS:
        msg = (
            f"{where}: expected at most {MAX_STEPS} control periods (duration x rate), got "
            f"{duration:g} s at {rate_hz:g} Hz = {steps} (see physics.scenario.MAX_STEPS)"
        )
        raise ConfigError(msg)


class Mode(Enum):
    """How the plant keeps time: lockstep (deterministic, as fast as possible) or realtime."""

    LOCKSTEP = "lockstep"
    REALTIME = "realtime"


@dataclass(frozen=True, slots=True)
class SetpointStep:
    """From time ``t`` (s after start) on, hold pose ``eta_d`` = [x, y, z, qw, qx, qy, qz] (NED)."""

    t: float
    eta_d: Vec


@dataclass(frozen=True, slots=True)
class Scenario:
    """One run. Times in s, rates in Hz, positions NED m, velocities body frame.

    Attributes:
        name: short name (file stem by default).
        description: one line for humans.
        duration: simulated time, s.
        mode: lockstep or realtime.
        rate_hz: state (and so control) rate.
        plant_step: the plant integrator's internal step, s.
        vehicle: the plant's vehicle file (built-in name or path).
        controller: the controller config (built-in name or path).
        current: constant irrotational current, NED, m/s.
        eta0, nu0: initial state.
        setpoints: the schedule, sorted by time; the first applies from t = 0.
        attitude_tol_deg, position_tol_m: the bands used for settling times in the summary.
        wrench_timeout: realtime mode: a wrench older than this means zero thrust, s.
        link, sensors: delays, dropouts, sensor rates and noise between the vehicle and the
            controller (``physics.link``); the defaults are ideal: the exact state at once.
        actuation: per-axis limits (the default) or thruster by thruster with a motor lag
            (``physics.actuation``).
        seed: seeds every random draw of the run (noise, jitter, dropouts), an int >= 0.
        ros2: the ``[ros2]`` table: also ROS 2 nodes on rmw_zenoh (``interfaces.ros2``).
        path: the file it came from ("" for one built in code).
    """

    name: str
    description: str
    duration: float
    mode: Mode
    rate_hz: float
    plant_step: float
    vehicle: str
    controller: str
    current: Vec
    eta0: Vec
    nu0: Vec
    setpoints: tuple[SetpointStep, ...]
    attitude_tol_deg: float = 0.5
    position_tol_m: float = 0.01
    wrench_timeout: float = 0.1
    link: LinkSpec = field(default_factory=LinkSpec)
    sensors: SensorSpec = field(default_factory=SensorSpec)
    actuation: ActuationSpec = field(default_factory=ActuationSpec)
    seed: int = 0
    ros2: Ros2Spec = field(default_factory=Ros2Spec)
    path: str = ""

    def setpoint_at(self, t: float) -> Vec:
        """eta_d in force at time t (s)."""
        eta_d = self.setpoints[0].eta_d
        for sp in self.setpoints:
            if sp.t <= t + 1e-12:
                eta_d = sp.eta_d
            else:
                break
        return eta_d

    @property
    def steps(self) -> int:
        """Number of control periods in the run."""
        return round(self.duration * self.rate_hz)

    def to_toml(self) -> str:
        """The scenario as TOML that ``from_toml`` reads back to an equal scenario (floats exact).

        Poses are written as position + quaternion, so nothing is lost to Euler angles.
        """

        def f(x: float) -> str:
            return repr(float(x))

        def lst(a: Vec) -> str:
            return "[" + ", ".join(f(x) for x in a) + "]"

        def q(text: str) -> str:
            return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'

        lines = [
            f"name = {q(self.name)}", f"description = {q(self.description)}",
            f"duration = {f(self.duration)}", f"mode = {q(self.mode.value)}",
            f"rate_hz = {f(self.rate_hz)}", f"plant_step = {f(self.plant_step)}",
            f"vehicle = {q(self.vehicle)}", f"controller = {q(self.controller)}",
            f"current = {lst(self.current)}", f"wrench_timeout = {f(self.wrench_timeout)}", "",
            "[initial]", f"position = {lst(self.eta0[:3])}", f"quaternion = {lst(self.eta0[3:])}",
            f"nu = {lst(self.nu0)}", "",
        ]  # fmt: skip
        for sp in self.setpoints:
            lines += ["[[setpoints]]", f"t = {f(sp.t)}", f"position = {lst(sp.eta_d[:3])}",
                      f"quaternion = {lst(sp.eta_d[3:])}", ""]  # fmt: skip
        lines += ["[criteria]", f"attitude_deg = {f(self.attitude_tol_deg)}",
                  f"position_m = {f(self.position_tol_m)}", ""]  # fmt: skip
        if self.seed:
            lines[10:10] = [f"seed = {self.seed}"]
        for name in ("state", "wrench"):
            ps = getattr(self.link, name)
            if not ps.ideal:
                lines += [f"[link.{name}]", f"delay = {f(ps.delay)}", f"jitter = {f(ps.jitter)}",
                          f"dropout = {f(ps.dropout)}", ""]  # fmt: skip
        for name in QUANTITIES:
            qs = getattr(self.sensors, name)
            if not qs.ideal:
                lines += [f"[sensors.{name}]"]
                if qs.rate_hz is not None:
                    lines += [f"rate_hz = {f(qs.rate_hz)}"]
                lines += [f"noise = {f(qs.noise)}", f"bias_walk = {f(qs.bias_walk)}", ""]
        if not self.actuation.per_axis:
            lines += [
                "[actuation]",
                f"model = {q(self.actuation.model)}",
                f"motor_time_constant = {f(self.actuation.motor_time_constant)}",
                "",
            ]
        if self.ros2 != Ros2Spec():
            lines += ["[ros2]", f"enabled = {str(self.ros2.enabled).lower()}"]
            if self.ros2.domain_id is not None:
                lines += [f"domain_id = {self.ros2.domain_id}"]
            lines += [""]
        return "\n".join(lines)

    @classmethod
    def from_toml(cls, path: str | Path) -> Scenario:
        """Load and validate a scenario file; ConfigError names the file and the field."""
        p = Path(path)
        data = load_toml(
            p, "scenario file", f"built-in scenarios: {', '.join(builtin_scenarios())}"
        )
        return cls.from_dict(data, path=str(p))

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, path: str = "<dict>") -> Scenario:
        """Build from the TOML layout; relative vehicle/controller paths resolve next to
        ``path``."""

        def err(field: str, expected: str, got: object) -> ConfigError:
            return ConfigError(f"{path}: {field}: expected {expected}, got {got!r}")

        def num(d: dict[str, Any], key: str, default: float | None, field: str,
                lo: float = -math.inf, lo_open: bool = False) -> float:  # fmt: skip
            v = d.get(key, default)
            if v is None:
                msg = f"{path}: {field}: missing (expected a number)"
                raise ConfigError(msg)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise err(field, "a finite number", v)
            if v < lo or (lo_open and v == lo):
                raise err(field, f"a number {'>' if lo_open else '>='} {lo}", v)
            return float(v)

        def known(d: dict[str, Any], allowed: frozenset[str], where: str) -> None:
            unknown = sorted(set(d) - allowed)
            if unknown:
                msg = (f"{path}: {where}{unknown[0]}: unknown key (expected one of "
                       f"{', '.join(sorted(allowed))})")  # fmt: skip
                raise ConfigError(msg)

        def vec(d: dict[str, Any], key: str, n: int, default: list[float], field: str,
                bound: float = math.inf, unit: str = "") -> Vec:  # fmt: skip
            v = d.get(key, default)
            if (not isinstance(v, list) or len(v) != n
                    or not all(isinstance(x, int | float) and not isinstance(x, bool)
                               and math.isfinite(x) for x in v)):  # fmt: skip
                raise err(field, f"a list of {n} finite numbers", v)
            a = np.array(v, dtype=np.float64)
            # angles one by one; a position or velocity by its length
            size = float(np.abs(a).max()) if unit == "deg" else float(np.linalg.norm(a))
            if size > bound:
                what = "each within +-" if unit == "deg" else "a length of at most "
                raise err(field, f"{what}{bound:g} {unit}", v)
            return a

        def pose(d: dict[str, Any], field: str, extra: frozenset[str]) -> Vec:
            if not isinstance(d, dict):
                raise err(field, "a table", d)
            known(d, extra | _POSE_KEYS, f"{field}.")
            p_n = vec(d, "position", 3, [0.0, 0.0, 0.0], f"{field}.position", MAX_POSITION_M, "m")
            if "quaternion" in d:
                if "rpy_deg" in d:
                    raise err(field, "either rpy_deg or quaternion, not both", sorted(d))
                q = vec(d, "quaternion", 4, [1.0, 0.0, 0.0, 0.0], f"{field}.quaternion")
                try:
                    q = check_unit_quaternion(q, f"{field}.quaternion")
                except ValueError as e:
                    msg = f"{path}: {e}"
                    raise ConfigError(msg) from None
            else:
                rpy = vec(
                    d, "rpy_deg", 3, [0.0, 0.0, 0.0], f"{field}.rpy_deg", MAX_ANGLE_DEG, "deg"
                )
                q = quat_from_euler(*np.radians(rpy))
            return np.concatenate([p_n, q])

        base = Path(path).parent if path != "<dict>" else Path.cwd()

        def ref(key: str, default: str) -> str:
            v = data.get(key, default)
            if not isinstance(v, str) or not v:
                raise err(key, "a name or a path", v)
            if v.endswith(".toml") and not Path(v).is_absolute():
                return str(base / v)
            return v

        if not isinstance(data, dict):
            raise err("the top level", "a table", data)
        known(data, _TOP_KEYS, "")
        mode_s = data.get("mode", "lockstep")
        try:
            mode = Mode(mode_s)
        except ValueError:
            raise err("mode", "'lockstep' or 'realtime'", mode_s) from None
        rate = num(data, "rate_hz", 100.0, "rate_hz", 0.0, lo_open=True)
        if rate > MAX_RATE_HZ:
            raise err("rate_hz", f"at most {MAX_RATE_HZ:g} Hz", rate)
        plant_step = num(data, "plant_step", 0.001, "plant_step", 0.0, lo_open=True)
        if plant_step > 0.005:
            raise err("plant_step", "at most 0.005 s (RK4 accuracy)", plant_step)
        initial = data.get("initial", {})
        eta0 = pose(initial, "initial", frozenset({"nu"}))
        nu0 = vec(initial, "nu", 6, [0.0] * 6, "initial.nu")
        for part, unit in ((slice(0, 3), "m/s"), (slice(3, 6), "rad/s")):
            if float(np.linalg.norm(nu0[part])) > MAX_SPEED:
                raise err("initial.nu", f"|{'linear' if unit == 'm/s' else 'angular'} velocity| "
                          f"<= {MAX_SPEED:g} {unit}", initial["nu"])  # fmt: skip
        raw_sps = data.get("setpoints")
        if not isinstance(raw_sps, list) or not raw_sps:
            raise err("setpoints", "at least one [[setpoints]] table", raw_sps)
        sps = []
        for i, sp in enumerate(raw_sps):
            field = f"setpoints[{i}]"
            if not isinstance(sp, dict):
                raise err(field, "a table", sp)
            t = num(sp, "t", 0.0 if i == 0 else None, f"{field}.t", 0.0)
            if t > MAX_DURATION_S:
                raise err(f"{field}.t", f"at most {MAX_DURATION_S:g} s", t)
            sps.append(SetpointStep(t=t, eta_d=pose(sp, field, frozenset({"t"}))))
        sps.sort(key=lambda s: s.t)
        if sps[0].t != 0.0:
            raise err("setpoints[0].t", "the first setpoint at t = 0", sps[0].t)
        crit = data.get("criteria", {})
        if not isinstance(crit, dict):
            raise err("criteria", "a table", crit)
        known(crit, _CRITERIA_KEYS, "criteria.")
        duration = num(data, "duration", None, "duration", 0.0, lo_open=True)
        if duration > MAX_DURATION_S:
            raise err("duration", f"at most {MAX_DURATION_S:g} s (24 h)", duration)
        check_steps(duration, rate, f"{path}: duration")
        name = data.get("name", Path(path).stem)
        if not isinstance(name, str) or not name or any(c in name for c in "/\\\x00"):
            raise err("name", "a non-empty string without '/'", name)
        wrench_timeout = num(data, "wrench_timeout", 0.1, "wrench_timeout", 0.0, True)
        if wrench_timeout > MAX_WAIT_S:
            raise err("wrench_timeout", f"at most {MAX_WAIT_S:g} s", wrench_timeout)
        description = data.get("description", "")
        if not isinstance(description, str):
            raise err("description", "a string", description)
        seed = data.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
            raise err("seed", "an integer in [0, 2^63)", seed)
        link = link_from_dict(data.get("link", {}), path)
        sensors = sensors_from_dict(data.get("sensors", {}), path, rate)
        actuation = actuation_from_dict(data.get("actuation", {}), path)
        return cls(
            name=name, description=description, duration=duration,
            mode=mode, rate_hz=rate, plant_step=plant_step,
            vehicle=ref("vehicle", "bluerov2_heavy"),
            controller=ref("controller", "bluerov2_heavy"),
            current=vec(data, "current", 3, [0.0, 0.0, 0.0], "current", MAX_SPEED, "m/s"),
            eta0=eta0, nu0=nu0, setpoints=tuple(sps),
            attitude_tol_deg=num(crit, "attitude_deg", 0.5, "criteria.attitude_deg", 0.0, True),
            position_tol_m=num(crit, "position_m", 0.01, "criteria.position_m", 0.0, True),
            wrench_timeout=wrench_timeout, link=link, sensors=sensors, seed=seed,
            actuation=actuation, ros2=ros2_from_dict(data.get("ros2"), path),
            path=path,
        )  # fmt: skip


def builtin_scenarios() -> list[str]:
    """Names of the scenarios shipped in ``physics/scenarios/``."""
    folder = resources.files("physics") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def scenario_path(name_or_path: str | Path) -> Path:
    """Resolve a built-in scenario name or a path."""
    s = str(name_or_path)
    if not s.endswith(".toml") and s in builtin_scenarios():
        return Path(str(resources.files("physics") / "scenarios" / f"{s}.toml"))
    return Path(s)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a built-in scenario by name or a scenario file by path."""
    return Scenario.from_toml(scenario_path(name_or_path))


_DUE_SLACK_S = 1e-9
"""A step is due this much before its t: t_rel comes from integer ns stamps, t is float s."""


def is_due(pending: list[SetpointStep], t_rel: float) -> bool:
    """Is the first of ``pending`` (sorted by t) due at t_rel, s after the first state's stamp?"""
    return bool(pending) and pending[0].t <= t_rel + _DUE_SLACK_S


def due_steps(pending: list[SetpointStep], t_rel: float) -> list[SetpointStep]:
    """Remove the steps due at t_rel from the front of ``pending`` and return them in order.

    The schedule rule of the controller loop, the recorder's derived setpoint channel and the
    report: a step applies from its t after the first state's stamp (the last one due wins).
    """
    due = []
    while pending and pending[0].t <= t_rel + _DUE_SLACK_S:
        due.append(pending.pop(0))
    return due
