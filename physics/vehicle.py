"""The vehicle description: one TOML file per vehicle, read by plant, controller and bridge.

Body frame at the centre of origin (CO): x forward, y starboard, z down; world frame NED.
Every quantity is SI. Fossen 2021 is cited for the matrices built from it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from interfaces.arrays import Mat3, Mat6, Vec, Vec3, Vec6
from interfaces.errors import ConfigError, load_toml
from physics.quaternion import skew
from physics.t200 import t200_curve

__all__ = [
    "BUILTIN_VEHICLES",
    "Thruster",
    "VehicleParams",
    "configuration_matrix",
    "load_vehicle",
    "vehicle_path",
]

BUILTIN_VEHICLES = ("bluerov2_heavy", "bluerov2_heavy_wu2018")
"""Vehicle files shipped in ``physics/vehicles/``; a name here is accepted wherever a path is."""


@dataclass(frozen=True, slots=True)
class Thruster:
    """One thruster: where it is and which way a positive force pushes.

    Attributes:
        position: r_i, body frame, m (from the CO).
        direction: e_i, unit vector, body frame: direction of the force for a positive command.
        f_min: most negative force it can give, N.
        f_max: most positive force it can give, N.
    """

    position: Vec3
    direction: Vec3
    f_min: float
    f_max: float


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """Rigid-body, hydrodynamic and actuator parameters of one vehicle (all SI, body frame at CO).

    Attributes:
        name: human-readable name.
        m: mass, kg.
        W: weight m g, N.
        B: buoyancy rho g V, N.
        I_g: inertia matrix about the CG, kg m^2 (3x3).
        r_g: centre of gravity, body frame, m.
        r_b: centre of buoyancy, body frame, m.
        added_mass: -X_udot, -Y_vdot, -Z_wdot, -K_pdot, -M_qdot, -N_rdot (positive), kg and kg m^2.
        D_lin: -X_u ... -N_r (positive linear damping), N s/m and N m s/rad.
        D_quad: -X_u|u| ... -N_r|r| (positive quadratic damping), N s^2/m^2 and N m s^2/rad^2.
        thrusters: the actuators (may be empty for a vehicle without thruster geometry).
        rho, g: water density kg/m^3 and gravity m/s^2 the file was written for.
        source: where the numbers come from.
    """

    name: str
    m: float
    W: float
    B: float
    I_g: Mat3
    r_g: Vec3
    r_b: Vec3
    added_mass: Vec6
    D_lin: Vec6
    D_quad: Vec6
    thrusters: tuple[Thruster, ...] = ()
    rho: float = 1000.0
    g: float = 9.82
    source: str = ""
    path: str = ""
    M_rb: Mat6 = field(init=False, repr=False)
    M_a: Mat6 = field(init=False, repr=False)
    M: Mat6 = field(init=False, repr=False)
    theta_star: Vec = field(init=False, repr=False)
    B_config: npt.NDArray[np.float64] = field(init=False, repr=False)
    tau_min: Vec6 = field(init=False, repr=False)
    tau_max: Vec6 = field(init=False, repr=False)

    def __post_init__(self) -> None:
        where = self.path or self.name
        _check(self.m > 0 and math.isfinite(self.m), where, "rigid_body.m", "a mass > 0 kg", self.m)
        _check(self.W > 0, where, "rigid_body.W", "a weight > 0 N", self.W)
        _check(self.B > 0, where, "rigid_body.B", "a buoyancy > 0 N", self.B)
        for name, arr in (("hydrodynamics.added_mass", self.added_mass),
                          ("hydrodynamics.linear_damping", self.D_lin),
                          ("hydrodynamics.quadratic_damping", self.D_quad)):  # fmt: skip
            _check(bool((arr >= 0).all()), where, name, "six values >= 0", arr.tolist())
        I_g = self.I_g
        _check(bool(np.allclose(I_g, I_g.T)), where, "rigid_body.inertia", "a symmetric matrix",
               I_g.tolist())  # fmt: skip
        _check(bool((np.linalg.eigvalsh(I_g) > 0).all()), where, "rigid_body.inertia",
               "a positive definite inertia (each of Ix, Iy, Iz > 0)", I_g.tolist())  # fmt: skip
        S_rg = skew(self.r_g)
        I_b = I_g - self.m * S_rg @ S_rg  # parallel-axis theorem, Fossen 2021 Eq. 3.37
        M_rb = np.block([[self.m * np.eye(3), -self.m * S_rg], [self.m * S_rg, I_b]])  # Eq. 3.44
        M_a = np.diag(self.added_mass)
        M = M_rb + M_a
        _check(bool((np.linalg.eigvalsh(M) > 0).all()), where, "M = M_rb + M_a",
               "a positive definite inertia matrix", np.round(M, 4).tolist())  # fmt: skip
        theta = np.empty(12)
        theta[0::2] = self.D_lin
        theta[1::2] = self.D_quad
        for k, v in (("M_rb", M_rb), ("M_a", M_a), ("M", M), ("theta_star", theta)):
            v.setflags(write=False)
            object.__setattr__(self, k, v)
        B_config, tau_min, tau_max = _actuation(self.thrusters, where)
        object.__setattr__(self, "B_config", B_config)
        object.__setattr__(self, "tau_min", tau_min)
        object.__setattr__(self, "tau_max", tau_max)

    @classmethod
    def from_toml(cls, path: str | Path) -> VehicleParams:
        """Load and validate a vehicle file; raises ConfigError naming the file and field."""
        p = Path(path)
        data = load_toml(p, "vehicle file", f"built-in vehicles: {', '.join(BUILTIN_VEHICLES)}")
        return cls.from_dict(data, path=str(p))

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, path: str = "<dict>") -> VehicleParams:
        """Build from the parsed TOML layout (see ``physics/vehicles/bluerov2_heavy.toml``)."""
        r = _Reader(data, path)
        r.only({"name", "source", "environment", "rigid_body", "hydrodynamics", "thrusters"})
        env = r.table("environment", required=False)
        env.only({"rho", "g"})
        rho = env.number("rho", default=1000.0, positive=True)
        g = env.number("g", default=9.82, positive=True)
        rb = r.table("rigid_body")
        rb.only({"m", "W", "B", "volume", "inertia", "r_g", "r_b"})
        m = rb.number("m", positive=True)
        W = rb.number("W", default=m * g, positive=True)
        if "B" in rb.data:
            B = rb.number("B", positive=True)
        else:
            B = rho * g * rb.number("volume", positive=True)
        inertia = rb.get("inertia")
        if isinstance(inertia, list) and len(inertia) == 3 and not isinstance(inertia[0], list):
            I_g = np.diag(rb.vector("inertia", 3))
        else:
            I_g = rb.matrix("inertia", (3, 3))
        hd = r.table("hydrodynamics")
        hd.only({"added_mass", "linear_damping", "quadratic_damping"})
        thrusters: list[Thruster] = []
        th = r.table("thrusters", required=False)
        th.only({"model", "voltage", "unit"})
        if th.data:
            model = th.get("model", "T200")
            if model != "T200":
                msg = f"{path}: [thrusters] model: expected 'T200', got {model!r}"
                raise ConfigError(msg)
            voltage = th.number("voltage", default=16.0, positive=True)
            try:
                curve = t200_curve(voltage)
            except ConfigError as err:
                msg = f"{path}: [thrusters] voltage: {err}"
                raise ConfigError(msg) from None
            units = th.get("unit", [])
            if not isinstance(units, list) or not units:
                msg = f"{path}: [thrusters] unit: expected a list of [[thrusters.unit]] tables"
                raise ConfigError(msg)
            for i, u in enumerate(units, start=1):
                ur = _Reader(u, path, f"thrusters.unit[{i}]")
                ur.only({"position", "direction"})
                e = ur.vector("direction", 3)
                n = float(np.linalg.norm(e))
                if abs(n - 1.0) > 0.01:
                    msg = (
                        f"{path}: [thrusters.unit[{i}]] direction: expected a unit vector, "
                        f"got norm {n:.4g}"
                    )
                    raise ConfigError(msg)
                thrusters.append(
                    Thruster(position=ur.vector("position", 3), direction=e / n,
                             f_min=curve.f_min, f_max=curve.f_max)
                )  # fmt: skip
        return cls(
            name=str(r.get("name", Path(path).stem)),
            m=m, W=W, B=B, I_g=I_g,
            r_g=rb.vector("r_g", 3, default=[0.0, 0.0, 0.0]),
            r_b=rb.vector("r_b", 3, default=[0.0, 0.0, 0.0]),
            added_mass=hd.vector("added_mass", 6, nonneg=True),
            D_lin=hd.vector("linear_damping", 6, nonneg=True),
            D_quad=hd.vector("quadratic_damping", 6, nonneg=True),
            thrusters=tuple(thrusters), rho=rho, g=g,
            source=str(r.get("source", "")), path=path,
        )  # fmt: skip


def vehicle_path(name_or_path: str | Path) -> Path:
    """Resolve a built-in vehicle name (``bluerov2_heavy``) or a file path to a path."""
    s = str(name_or_path)
    if s in BUILTIN_VEHICLES:
        return Path(str(resources.files("physics") / "vehicles" / f"{s}.toml"))
    return Path(s)


def load_vehicle(name_or_path: str | Path = "bluerov2_heavy") -> VehicleParams:
    """Load a built-in vehicle by name or a vehicle file by path."""
    return VehicleParams.from_toml(vehicle_path(name_or_path))


def configuration_matrix(thrusters: Sequence[Thruster]) -> npt.NDArray[np.float64]:
    """Thrust configuration matrix B (6 x n): tau = B f for thruster forces f (n,), N.

    Column i is [e_i; r_i x e_i] (Fossen 2021's thrust configuration matrix): the body-frame
    force (N) and moment about the CO (N m) of a unit force along the thruster's direction e_i
    applied at r_i. Returns a new (6, 0) array for no thrusters.
    """
    if not thrusters:
        return np.zeros((6, 0))
    return np.array([np.concatenate([t.direction, np.cross(t.position, t.direction)])
                     for t in thrusters]).T  # fmt: skip


def _actuation(thrusters: tuple[Thruster, ...], where: str) -> tuple[Any, Vec6, Vec6]:
    """Configuration matrix B (6 x n, columns [e_i; r_i x e_i]) and per-axis wrench limits.

    tau_max[k] is the largest tau_k the thrusters give with every other wrench component zero
    (a linear programme per axis); tau_min[k] likewise the most negative. Without thrusters both
    are infinite.
    """
    if not thrusters:
        B = np.zeros((6, 0))
        return B, np.full(6, -np.inf), np.full(6, np.inf)
    key = tuple((t.position.tobytes(), t.direction.tobytes(), t.f_min, t.f_max) for t in thrusters)
    cached = _ACTUATION_CACHE.get(key)
    if cached is None:
        cached = _ACTUATION_CACHE[key] = _solve_actuation(thrusters, where)
    return cached


_ACTUATION_CACHE: dict[tuple[tuple[bytes, bytes, float, float], ...], tuple[Any, Vec6, Vec6]] = {}
"""The limits by thruster geometry: six linear programmes take about 0.1 s, and a campaign that
scales a vehicle's mass or damping per run keeps its thrusters (the arrays are read-only)."""


def _solve_actuation(thrusters: tuple[Thruster, ...], where: str) -> tuple[Any, Vec6, Vec6]:
    B = configuration_matrix(thrusters)
    rank = int(np.linalg.matrix_rank(B, tol=1e-6))
    if rank < 6:
        msg = (f"{where}: [thrusters] the configuration matrix has rank {rank}; expected 6 "
               "(the thrusters cannot produce every wrench)")  # fmt: skip
        raise ConfigError(msg)
    from scipy.optimize import linprog  # load-time only; keeps the import light for the cores

    bounds = [(t.f_min, t.f_max) for t in thrusters]
    tau_min, tau_max = np.empty(6), np.empty(6)
    for k in range(6):
        others = [i for i in range(6) if i != k]
        for sign, out in ((-1.0, tau_max), (1.0, tau_min)):
            res = linprog(sign * B[k], A_eq=B[others], b_eq=np.zeros(5), bounds=bounds,
                          method="highs")  # fmt: skip
            if not res.success:
                msg = (
                    f"{where}: [thrusters] could not compute the wrench limit of axis {k}: "
                    f"{res.message}"
                )
                raise ConfigError(msg)
            out[k] = float(B[k] @ res.x)
    for arr in (B, tau_min, tau_max):
        arr.setflags(write=False)
    return B, tau_min, tau_max


def _check(ok: bool, where: str, field_name: str, expected: str, got: object) -> None:
    if not ok:
        msg = f"{where}: {field_name}: expected {expected}, got {got}"
        raise ConfigError(msg)


class _Reader:
    """Typed access to one TOML table, with errors that name the file, table and field."""

    def __init__(self, data: object, path: str, section: str = "") -> None:
        if not isinstance(data, dict):
            msg = f"{path}: [{section}]: expected a table, got {type(data).__name__}"
            raise ConfigError(msg)
        self.data: dict[str, Any] = data
        self.path = path
        self.section = section

    def _name(self, key: str) -> str:
        return f"{self.path}: [{self.section}] {key}" if self.section else f"{self.path}: {key}"

    def get(self, key: str, default: Any = None) -> Any:
        return self.data.get(key, default)

    def only(self, known: set[str]) -> None:
        """ConfigError naming the first key of this table that is not in ``known`` (a typo)."""
        unknown = sorted(set(self.data) - known)
        if unknown:
            msg = (f"{self._name(unknown[0])}: unknown key (expected one of "
                   f"{', '.join(sorted(known))})")  # fmt: skip
            raise ConfigError(msg)

    def table(self, key: str, *, required: bool = True) -> _Reader:
        sub = f"{self.section}.{key}" if self.section else key
        if key not in self.data:
            if required:
                msg = f"{self.path}: missing table [{sub}]"
                raise ConfigError(msg)
            return _Reader({}, self.path, sub)
        return _Reader(self.data[key], self.path, sub)

    def number(self, key: str, *, default: float | None = None, positive: bool = False) -> float:
        if key not in self.data:
            if default is None:
                msg = f"{self._name(key)}: missing (expected a number)"
                raise ConfigError(msg)
            return float(default)
        v = self.data[key]
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            msg = f"{self._name(key)}: expected a finite number, got {v!r}"
            raise ConfigError(msg)
        if positive and v <= 0:
            msg = f"{self._name(key)}: expected a value > 0, got {v!r}"
            raise ConfigError(msg)
        return float(v)

    def vector(self, key: str, n: int, *, default: list[float] | None = None,
               nonneg: bool = False) -> Vec:  # fmt: skip
        if key not in self.data:
            if default is None:
                msg = f"{self._name(key)}: missing (expected a list of {n} numbers)"
                raise ConfigError(msg)
            return np.array(default, dtype=np.float64)
        v = self.data[key]
        ok = (isinstance(v, list) and len(v) == n
              and all(isinstance(x, int | float) and not isinstance(x, bool)
                      for x in v))  # fmt: skip
        if not ok or not all(math.isfinite(x) for x in v):
            msg = f"{self._name(key)}: expected a list of {n} finite numbers, got {v!r}"
            raise ConfigError(msg)
        arr = np.array(v, dtype=np.float64)
        if nonneg and (arr < 0).any():
            msg = f"{self._name(key)}: expected values >= 0, got {v!r}"
            raise ConfigError(msg)
        return arr

    def matrix(self, key: str, shape: tuple[int, int]) -> Vec:
        v = self.data.get(key)
        try:
            arr = np.array(v, dtype=np.float64)
        except (TypeError, ValueError):
            arr = np.zeros(0)
        if arr.shape != shape or not np.isfinite(arr).all():
            msg = (f"{self._name(key)}: expected {shape[0]} numbers or a {shape[0]}x{shape[1]} "
                   f"matrix, got {v!r}")  # fmt: skip
            raise ConfigError(msg)
        return arr
