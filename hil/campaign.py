"""Campaign files: many randomised runs of one base scenario, and what each run draws.

A campaign is TOML (see ``hil/campaigns/random_goals.toml``, annotated). It names a base
scenario, the number of runs, a seed, pass criteria, optionally the controller config, and in
``[vary]`` what to randomise: each entry is a dotted path into the scenario's tables (a list item
by its index, ``setpoints.0.position``) set to a distribution. Paths are not checked against a
list of fields: whatever the scenario format accepts (including tables added to it later) can be
varied, and each drawn scenario is validated by the scenario loader itself. ``[plant_scale]``
scales the plant's vehicle parameters relative to the vehicle the run uses.

Distributions (a table with one of these forms):

- ``{ uniform = [lo, hi] }``: a number; ``{ uniform = [[lo, hi], ...] }``: a list, per element;
- ``{ choice = [a, b, ...] }``: one of the values (numbers, strings, lists), equally likely;
- ``{ scale = [lo, hi] }``: the base scenario's value (a number or a list) times a factor;
- ``{ speed = S | [lo, hi], direction_deg = D | [lo, hi] }``: a horizontal NED vector
  [S cos D, S sin D, 0] (a current).

Each field's draw for run ``i`` comes from its own generator seeded with (seed, i, the field's
path), so a run's inputs depend on nothing but the seed and its index: not on the workers, their
number or the order runs finish in, and not on which other fields a campaign varies.
"""

from __future__ import annotations

import copy
import math
import zlib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Final

import numpy as np

from interfaces.errors import ConfigError, load_toml
from physics.scenario import Scenario, scenario_path

__all__ = [
    "MAX_RUNS",
    "PLANT_SCALE_KEYS",
    "Campaign",
    "Draw",
    "builtin_campaigns",
    "campaign_path",
    "dump_toml",
    "load_campaign",
]

MAX_RUNS: Final = 1_000_000
PLANT_SCALE_KEYS: Final = ("mass", "inertia", "added_mass", "linear_damping", "quadratic_damping")
"""What ``[plant_scale]`` may scale: mass (m, and the weight W = m g with it), the inertia about
the CG, and the six added-mass, linear and quadratic damping coefficients."""
MAX_SCALE: Final = 10.0
_TOP_KEYS: Final = frozenset({"name", "description", "scenario", "runs", "seed", "config",
                              "duration", "criteria", "vary", "plant_scale"})  # fmt: skip
_CRITERIA_KEYS: Final = frozenset({"position_m", "attitude_deg", "time_limit_s"})
_KINDS: Final = ("uniform", "choice", "scale", "speed")
_POSE_ALTERNATIVES: Final = {"rpy_deg": "quaternion", "quaternion": "rpy_deg"}
"""Setting one way of giving an attitude removes the other from the same table (the scenario
loader takes one of them, not both)."""


def builtin_campaigns() -> list[str]:
    """Names of the campaigns shipped in ``hil/campaigns/``."""
    folder = resources.files("hil") / "campaigns"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def campaign_path(name_or_path: str | Path) -> Path:
    """Resolve a built-in campaign name or a path."""
    s = str(name_or_path)
    if not s.endswith(".toml") and s in builtin_campaigns():
        return Path(str(resources.files("hil") / "campaigns" / f"{s}.toml"))
    return Path(s)


def _rng(seed: int, run: int, path: str) -> np.random.Generator:
    key = zlib.crc32(path.encode())
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(run, key)))


@dataclass(frozen=True, slots=True)
class Distribution:
    """One ``[vary]`` or ``[plant_scale]`` entry (see the module docstring for the kinds)."""

    path: str
    kind: str
    lo: tuple[float, ...] = ()
    hi: tuple[float, ...] = ()
    options: tuple[Any, ...] = ()
    scalar: bool = True

    def draw(self, seed: int, run: int, base: Any) -> Any:
        """The value for ``run``; ``base`` is the base scenario's value (for ``scale``)."""
        rng = _rng(seed, run, self.path)
        if self.kind == "choice":
            return copy.deepcopy(self.options[int(rng.integers(len(self.options)))])
        u = [float(x) for x in rng.uniform(self.lo, self.hi)]
        if self.kind == "uniform":
            return u[0] if self.scalar else u
        if self.kind == "speed":
            s, d = u[0], math.radians(u[1])
            return [s * math.cos(d), s * math.sin(d), 0.0]
        return _scaled(base, u[0], self.path)  # scale

    def corners(self, base: Any) -> list[Any]:
        """Extreme values (each end of each range, every option): checked at load."""
        if self.kind == "choice":
            return list(self.options)
        if self.kind == "uniform":
            return [x[0] if self.scalar else list(x) for x in (self.lo, self.hi)]
        if self.kind == "speed":
            ends = [(s, math.radians(d)) for s in (self.lo[0], self.hi[0])
                    for d in (self.lo[1], self.hi[1])]  # fmt: skip
            return [[s * math.cos(d), s * math.sin(d), 0.0] for s, d in ends]
        return [_scaled(base, f, self.path) for f in (self.lo[0], self.hi[0])]


def _scaled(base: Any, f: float, path: str) -> Any:
    if isinstance(base, list):
        return [float(x) * f for x in base]
    if isinstance(base, int | float) and not isinstance(base, bool):
        return float(base) * f
    msg = f"vary.{path}: scale: the base value is not a number or a list of numbers: {base!r}"
    raise ConfigError(msg)


@dataclass(frozen=True, slots=True)
class Draw:
    """What one run drew: the scenario as a TOML table, the plant's scaling factors, and the
    drawn values by path (for the results table)."""

    run: int
    scenario: dict[str, Any]
    plant_scale: dict[str, list[float]]
    values: dict[str, Any]


@dataclass(frozen=True, slots=True)
class Campaign:
    """A validated campaign file.

    Attributes:
        name, description: for humans.
        path: the campaign file.
        base: the base scenario's TOML table, with its vehicle and controller references made
            absolute (so a drawn scenario can be written anywhere), the campaign's criteria and
            ``config`` applied.
        base_path: the base scenario file.
        runs, seed: how many runs, and the seed of every draw.
        time_limit_s: a run passes if both errors settle within this long after the last
            setpoint change (None: by the end of the run).
        vary: the scenario fields drawn per run.
        plant_scale: the vehicle parameters scaled per run (see PLANT_SCALE_KEYS).
        source: the campaign's TOML table as read (kept in the results for --rerun).
    """

    name: str
    description: str
    path: str
    base: dict[str, Any]
    base_path: str
    runs: int
    seed: int
    time_limit_s: float | None
    vary: tuple[Distribution, ...]
    plant_scale: tuple[Distribution, ...]
    source: dict[str, Any] = field(repr=False)

    def draw(self, run: int) -> Draw:
        """The inputs of run ``run`` (0 <= run): a function of (seed, run) alone."""
        data = copy.deepcopy(self.base)
        values: dict[str, Any] = {}
        for d in self.vary:
            base_value = _get(self.base, d.path) if d.kind == "scale" else None
            v = d.draw(self.seed, run, base_value)
            _set(data, d.path, v, self.path)
            values[d.path] = v
        scale: dict[str, list[float]] = {}
        for d in self.plant_scale:
            v = d.draw(self.seed, run, None)
            scale[d.path] = [v] if d.scalar else list(v)
            values[f"plant_scale.{d.path}"] = v
        return Draw(run=run, scenario=data, plant_scale=scale, values=values)

    def scenario_of(self, draw: Draw) -> Scenario:
        """The drawn scenario, validated; ConfigError naming the run and the field."""
        try:
            return Scenario.from_dict(draw.scenario, path=self.base_path)
        except ConfigError as e:
            msg = f"{self.path}: run {draw.run}: the drawn scenario is invalid: {e}"
            raise ConfigError(msg) from None


def _split(path: str) -> list[str]:
    return path.split(".")


def _get(data: Any, path: str) -> Any:
    node = data
    for part in _split(path):
        if isinstance(node, dict) and part in node:
            node = node[part]
        elif isinstance(node, list) and part.isdigit() and int(part) < len(node):
            node = node[int(part)]
        else:
            return None
    return node


def _set(data: dict[str, Any], path: str, value: Any, where: str) -> None:
    """Set ``path`` in the scenario table; missing tables are created, list items must exist."""
    parts = _split(path)
    node: Any = data
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        here = ".".join(parts[: i + 1])
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                msg = (f"{where}: vary.{path}: {here}: the base scenario has no item {part} "
                       f"(it has {len(node)})")  # fmt: skip
                raise ConfigError(msg)
            if last:
                node[int(part)] = value
            else:
                node = node[int(part)]
        elif isinstance(node, dict):
            if last:
                node[part] = value
                other = _POSE_ALTERNATIVES.get(part)
                if other is not None:
                    node.pop(other, None)
            else:
                node = node.setdefault(part, {})
        else:
            msg = f"{where}: vary.{path}: {'.'.join(parts[:i])} is a value, not a table or list"
            raise ConfigError(msg)


def _leaves(tree: dict[str, Any], prefix: str = "") -> list[tuple[str, dict[str, Any]]]:
    """(dotted path, distribution table) for each distribution under ``tree``."""
    out: list[tuple[str, dict[str, Any]]] = []
    for k, v in tree.items():
        path = f"{prefix}{k}"
        # a kind's value is a number or a list: a scenario table with a field of that name
        # (a "speed" in some table) is a table to descend into, its value a distribution
        if isinstance(v, dict) and any(k2 in v and not isinstance(v[k2], dict) for k2 in _KINDS):
            out.append((path, v))
        elif isinstance(v, dict) and v:
            out.extend(_leaves(v, f"{path}."))
        else:
            msg = (f"vary.{path}: expected a distribution ({{ uniform = [lo, hi] }}, "
                   f"{{ choice = [...] }}, {{ scale = [lo, hi] }} or {{ speed = ..., "
                   f"direction_deg = ... }}), got {v!r}")  # fmt: skip
            raise ConfigError(msg)
    return out


def _finite(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _range(v: Any, field: str) -> tuple[float, float]:
    """A number (a fixed value) or [lo, hi] with lo <= hi, finite."""
    if _finite(v):
        return float(v), float(v)
    if isinstance(v, list) and len(v) == 2 and all(_finite(x) for x in v) and v[0] <= v[1]:
        return float(v[0]), float(v[1])
    msg = f"{field}: expected a number or [lo, hi] with finite lo <= hi, got {v!r}"
    raise ConfigError(msg)


def _distribution(path: str, d: dict[str, Any], field: str) -> Distribution:
    kinds = [k for k in _KINDS if k in d]
    allowed = {"speed": {"speed", "direction_deg"}}.get(kinds[0], {kinds[0]})
    if len(kinds) > 1 or set(d) - allowed:
        extra = sorted(set(d) - allowed) or kinds[1:]
        msg = (f"{field}.{extra[0]}: unknown key or a second kind (expected one of "
               f"{', '.join(sorted(allowed))})")  # fmt: skip
        raise ConfigError(msg)
    kind = kinds[0]
    v = d[kind]
    if kind == "choice":
        if not isinstance(v, list) or not v:
            msg = f"{field}.choice: expected a non-empty list of values, got {v!r}"
            raise ConfigError(msg)
        return Distribution(path, kind, options=tuple(v))
    if kind == "speed":
        s = _range(v, f"{field}.speed")
        if s[0] < 0:
            msg = f"{field}.speed: expected speeds >= 0 m/s, got {v!r}"
            raise ConfigError(msg)
        dr = _range(d.get("direction_deg", [0.0, 360.0]), f"{field}.direction_deg")
        return Distribution(path, kind, lo=(s[0], dr[0]), hi=(s[1], dr[1]))
    if kind == "uniform" and isinstance(v, list) and v and all(isinstance(x, list) for x in v):
        rs = [_range(x, f"{field}.uniform[{i}]") for i, x in enumerate(v)]
        return Distribution(path, kind, lo=tuple(r[0] for r in rs), hi=tuple(r[1] for r in rs),
                            scalar=False)  # fmt: skip
    lo, hi = _range(v, f"{field}.{kind}")
    if kind == "scale" and (lo < 0 or hi > MAX_SCALE):
        msg = f"{field}.scale: expected factors in [0, {MAX_SCALE:g}], got {v!r}"
        raise ConfigError(msg)
    return Distribution(path, kind, lo=(lo,), hi=(hi,))


def _plant_scale(tree: Any, where: str) -> tuple[Distribution, ...]:
    if not isinstance(tree, dict):
        msg = f"{where}: plant_scale: expected a table, got {tree!r}"
        raise ConfigError(msg)
    out = []
    for k, v in tree.items():
        field = f"{where}: plant_scale.{k}"
        if k not in PLANT_SCALE_KEYS:
            msg = f"{field}: unknown key (expected one of {', '.join(PLANT_SCALE_KEYS)})"
            raise ConfigError(msg)
        per_axis = isinstance(v, list) and bool(v) and all(isinstance(x, list) for x in v)
        if per_axis and (k == "mass" or len(v) not in (3, 6) or (len(v) == 3) != (k == "inertia")):
            n = {"mass": "no", "inertia": "3"}.get(k, "6")
            msg = f"{field}: expected [lo, hi] or {n} per-axis ranges, got {len(v)}"
            raise ConfigError(msg)
        rs = [_range(x, f"{field}[{i}]") for i, x in enumerate(v)] if per_axis else [
            _range(v, field)]  # fmt: skip
        if any(r[0] <= 0 or r[1] > MAX_SCALE for r in rs):
            msg = f"{field}: expected factors in (0, {MAX_SCALE:g}], got {v!r}"
            raise ConfigError(msg)
        out.append(Distribution(k, "uniform", lo=tuple(r[0] for r in rs),
                                hi=tuple(r[1] for r in rs), scalar=not per_axis))  # fmt: skip
    return tuple(out)


def load_campaign(name_or_path: str | Path, *, config: str | None = None,
                  runs: int | None = None, seed: int | None = None,
                  duration: float | None = None) -> Campaign:  # fmt: skip
    """Load and validate a campaign (built-in name or path); the keyword arguments override the
    file's values. ConfigError names the file and the field."""
    p = campaign_path(name_or_path)
    data = load_toml(p, "campaign file", f"built-in campaigns: {', '.join(builtin_campaigns())}")
    return campaign_from_dict(data, path=str(p), config=config, runs=runs, seed=seed,
                              duration=duration)  # fmt: skip


def campaign_from_dict(data: dict[str, Any], *, path: str, config: str | None = None,
                       runs: int | None = None, seed: int | None = None,
                       duration: float | None = None) -> Campaign:  # fmt: skip
    """Build a campaign from its TOML table (see ``load_campaign``)."""
    source = copy.deepcopy(data)
    where = path
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        msg = f"{where}: {unknown[0]}: unknown key (expected one of {', '.join(sorted(_TOP_KEYS))})"
        raise ConfigError(msg)
    base_dir = Path(path).parent

    def ref(v: Any, key: str) -> str:
        if not isinstance(v, str) or not v:
            msg = f"{where}: {key}: expected a name or a path, got {v!r}"
            raise ConfigError(msg)
        if v.endswith(".toml") and not Path(v).is_absolute():
            return str((base_dir / v).resolve())
        return v

    if "scenario" not in data:
        msg = f"{where}: scenario: missing (expected the base scenario's name or path)"
        raise ConfigError(msg)
    sc_path = scenario_path(ref(data["scenario"], "scenario"))
    try:
        base_scenario = Scenario.from_toml(sc_path)
        base = load_toml(sc_path, "scenario file")
    except ConfigError as e:
        msg = f"{where}: scenario: {e}"
        raise ConfigError(msg) from None
    base["vehicle"] = str(Path(base_scenario.vehicle).resolve()) if base_scenario.vehicle.endswith(
        ".toml") else base_scenario.vehicle  # fmt: skip
    base["controller"] = (str(Path(base_scenario.controller).resolve())
                          if base_scenario.controller.endswith(".toml")
                          else base_scenario.controller)  # fmt: skip
    cfg = config if config is not None else (ref(data["config"], "config") if "config" in data
                                              else None)  # fmt: skip
    if cfg is not None:
        base["controller"] = str(Path(cfg).resolve()) if cfg.endswith(".toml") else cfg
    if duration is not None or "duration" in data:
        d = duration if duration is not None else data["duration"]
        if not _finite(d) or d <= 0:
            msg = f"{where}: duration: expected a number of seconds > 0, got {d!r}"
            raise ConfigError(msg)
        base["duration"] = float(d)

    def integer(key: str, default: int | None, lo: int, hi: int, override: int | None) -> int:
        v = override if override is not None else data.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            msg = f"{where}: {key}: expected an integer in [{lo}, {hi}], got {v!r}"
            raise ConfigError(msg)
        return v

    n_runs = integer("runs", None, 1, MAX_RUNS, runs)
    seed_v = integer("seed", 0, 0, 2**63 - 1, seed)
    crit = data.get("criteria", {})
    if not isinstance(crit, dict):
        msg = f"{where}: criteria: expected a table, got {crit!r}"
        raise ConfigError(msg)
    bad = sorted(set(crit) - _CRITERIA_KEYS)
    if bad:
        msg = (f"{where}: criteria.{bad[0]}: unknown key (expected one of "
               f"{', '.join(sorted(_CRITERIA_KEYS))})")  # fmt: skip
        raise ConfigError(msg)
    for key in ("position_m", "attitude_deg"):
        if key in crit:
            if not _finite(crit[key]) or crit[key] <= 0:
                msg = f"{where}: criteria.{key}: expected a band > 0, got {crit[key]!r}"
                raise ConfigError(msg)
            base.setdefault("criteria", {})[key] = float(crit[key])
    time_limit = crit.get("time_limit_s")
    if time_limit is not None and (not _finite(time_limit) or time_limit <= 0):
        msg = (
            f"{where}: criteria.time_limit_s: expected a number of seconds > 0, got {time_limit!r}"
        )
        raise ConfigError(msg)
    vary_tree = data.get("vary", {})
    if not isinstance(vary_tree, dict):
        msg = f"{where}: vary: expected a table, got {vary_tree!r}"
        raise ConfigError(msg)
    try:
        leaves = _leaves(vary_tree)
    except ConfigError as e:
        msg = f"{where}: {e}"
        raise ConfigError(msg) from None
    vary = tuple(_distribution(p_, d, f"{where}: vary.{p_}") for p_, d in leaves)
    name = data.get("name", Path(path).stem)
    description = data.get("description", "")
    if not isinstance(name, str) or not name or any(c in name for c in "/\\\x00"):
        msg = f"{where}: name: expected a non-empty string without '/', got {name!r}"
        raise ConfigError(msg)
    if not isinstance(description, str):
        msg = f"{where}: description: expected a string, got {description!r}"
        raise ConfigError(msg)
    camp = Campaign(
        name=name, description=description, path=path, base=base, base_path=str(sc_path),
        runs=n_runs, seed=seed_v, time_limit_s=None if time_limit is None else float(time_limit),
        vary=vary, plant_scale=_plant_scale(data.get("plant_scale", {}), where), source=source,
    )  # fmt: skip
    _check_corners(camp)
    return camp


def _check_corners(camp: Campaign) -> None:
    """Every end of every range and every option gives a valid scenario (and vehicle): a bad
    range is refused at load, not in run 517."""
    from dp_service.configs import load_controller_config
    from hil.campaign_run import plant_of

    try:
        load_controller_config(camp.base["controller"])
    except ConfigError as e:
        msg = f"{camp.path}: config: {e}"
        raise ConfigError(msg) from None
    probes: list[dict[str, Any]] = []
    for d in camp.vary:
        base_value = _get(camp.base, d.path) if d.kind == "scale" else None
        for v in d.corners(base_value):
            data = copy.deepcopy(camp.base)
            _set(data, d.path, v, camp.path)
            probes.append(data)
    for data in probes or [copy.deepcopy(camp.base)]:
        try:
            sc = Scenario.from_dict(data, path=camp.base_path)
        except ConfigError as e:
            msg = f"{camp.path}: vary: a value at the end of a range gives an invalid scenario: {e}"
            raise ConfigError(msg) from None
        for scale in _scale_corners(camp):
            plant_of(sc.vehicle, scale, camp.path)


def _scale_corners(camp: Campaign) -> list[dict[str, list[float]]]:
    if not camp.plant_scale:
        return [{}]
    return [{d.path: list(d.lo) for d in camp.plant_scale},
            {d.path: list(d.hi) for d in camp.plant_scale}]  # fmt: skip


def dump_toml(data: dict[str, Any]) -> str:
    """``data`` (a TOML table as tomllib reads it) as TOML text that reads back equal; floats
    exactly (repr)."""

    def scalar(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int):
            return str(v)
        if isinstance(v, float):
            if math.isnan(v):
                return "nan"
            if math.isinf(v):
                return "inf" if v > 0 else "-inf"
            return repr(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
        if isinstance(v, list):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{key(k)} = {scalar(x)}" for k, x in v.items()) + " }"
        msg = f"cannot write {type(v).__name__} as TOML: {v!r}"
        raise TypeError(msg)

    def key(k: str) -> str:
        bare = k and all(c.isalnum() or c in "-_" for c in k) and k.isascii()
        return k if bare else scalar(k)

    def is_table_array(v: Any) -> bool:
        return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)

    lines: list[str] = []

    def table(d: dict[str, Any], prefix: str) -> None:
        for k, v in d.items():
            if not isinstance(v, dict) and not is_table_array(v):
                lines.append(f"{key(k)} = {scalar(v)}")
        for k, v in d.items():
            name = f"{prefix}{key(k)}"
            if isinstance(v, dict):
                lines.extend(["", f"[{name}]"])
                table(v, f"{name}.")
            elif is_table_array(v):
                for item in v:
                    lines.extend(["", f"[[{name}]]"])
                    table(item, f"{name}.")

    table(data, "")
    return "\n".join(lines) + "\n"
