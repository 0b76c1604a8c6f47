"""Controller configuration: gains, inertia and the optional practical guards, validated once.

A ``ControllerConfig`` is built either from keyword arguments or from a TOML file
(``dp_service/configs/bluerov2_heavy.toml`` documents the layout). The inertia matrix M comes from
the vehicle description (``physics.vehicle``), so the plant and the controller share one source
of truth, unless the file overrides it.

Every guard is off unless configured; with none configured ``dp_service.controller.step`` is the
bare control law of docs/control-law.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
import numpy.typing as npt

from dp_service.kernel import PARAMETERS
from dp_service.predictor import MAX_PREDICTOR_DELAY_S
from interfaces.arrays import Mat6, Vec, Vec6
from interfaces.errors import ConfigError, load_toml
from physics.vehicle import BUILTIN_VEHICLES, VehicleParams, load_vehicle, vehicle_path

__all__ = ["DEFAULT_CONFIG_PATH", "DEFAULT_ETA_E_MIN", "ControllerConfig"]

DEFAULT_CONFIG_PATH = Path(__file__).resolve().parent / "configs" / "bluerov2_heavy.toml"
"""The shipped, tuned configuration for the BlueROV2 Heavy."""

DEFAULT_ETA_E_MIN = 0.05
"""Default lower bound on eta_e in J_e^-1: acts beyond 2 acos(0.05) = 174.3 deg attitude error."""

# Where each field lives in the TOML file, for error messages of a config read from a file.
_TOML_LABELS = {
    "M": "M",
    "K1": "[gains] K1",
    "K2": "[gains] K2",
    "gamma_theta": "[gains] gamma_theta",
    "gamma_d": "[gains] gamma_d",
    "tau_min": "[guards] tau_min",
    "tau_max": "[guards] tau_max",
    "theta_min": "[guards] theta_min",
    "theta_max": "[guards] theta_max",
    "tau_d_max": "[guards] tau_d_max",
    "freeze_on_saturation": "[guards] freeze_on_saturation",
    "eta_e_min": "[guards] eta_e_min",
    "predictor_delay": "[guards] predictor_delay",
}
_TOP_KEYS = {"name", "description", "vehicle", "M", "gains", "guards", "setpoint_limits"}
"""``setpoint_limits`` belongs to dp-service (dp_service.loop.SetpointLimits), not to the law."""
_GAIN_KEYS = {"K1", "K2", "gamma_theta", "gamma_d"}
_GUARD_KEYS = {"tau_limits", "tau_min", "tau_max", "theta_min", "theta_max", "tau_d_max",
               "freeze_on_saturation", "eta_e_min", "predictor_delay"}  # fmt: skip


@dataclass(frozen=True, eq=False, init=False, slots=True)
class ControllerConfig:
    """Validated, immutable parameters of the adaptive backstepping DP law (all SI, body frame).

    Attributes:
        M: 6x6 inertia matrix M = M_rb + M_a the law assumes (kg, kg m, kg m^2), symmetric
            positive definite (docs/control-law.md A.2; Fossen 2021 Eq. 3.44 plus added mass).
        K1: (6,) diagonal of K1 > 0, 1/s: bandwidth of the kinematic loop (alpha = -J_e^-1 K1 z1).
        K2: (6,) diagonal of K2 > 0, N s/m (surge, sway, heave) and N m s/rad (roll, pitch, yaw):
            damping injected on the velocity error z2.
        gamma_theta: (12,) diagonal of Gamma_theta >= 0, interleaved like Theta
            [d_lin_1, d_quad_1, ..., d_lin_6, d_quad_6]: adaptation gain of the damping estimate.
        gamma_d: (6,) diagonal of Gamma_d >= 0, N/(m/s s) and N m/(rad/s s): adaptation gain of
            the disturbance estimate tau_d_hat.
        tau_min, tau_max: (6,) per-axis wrench limits, N and N m, or None (no saturation).
        theta_min, theta_max: (12,) box on Theta_hat applied as a projection, or None (unbounded).
        tau_d_max: (6,) |tau_d_hat_i| <= tau_d_max_i applied as a projection, or None.
        freeze_on_saturation: stop integrating Theta_hat[2i:2i+2] and tau_d_hat[i] while axis i
            saturates (needs tau limits).
        eta_e_min: 0 < eta_e_min < 1; J_e^-1 uses max(eta_e, eta_e_min) so the virtual control
            stays bounded near a 180 deg attitude error (det J_e = eta_e).
        predictor_delay: the loop delay (state path plus wrench path), s, over which the delay
            guard carries each measured state before the law sees it (``dp_service.predictor``);
            0: off, the bare law.
        vehicle: the vehicle M was taken from ("" when M was given directly).
        source: the file the config was read from ("" when built from keyword arguments).
    """

    M: Mat6
    K1: Vec6
    K2: Vec6
    gamma_theta: Vec
    gamma_d: Vec6
    tau_min: Vec6 | None
    tau_max: Vec6 | None
    theta_min: Vec | None
    theta_max: Vec | None
    tau_d_max: Vec6 | None
    freeze_on_saturation: bool
    eta_e_min: float
    predictor_delay: float
    vehicle: str
    source: str
    _kernel: tuple[Any, ...] = field(repr=False)
    """(P, off): the constants as ``dp_service.kernel.law`` takes them."""

    def __init__(
        self,
        *,
        M: npt.ArrayLike,
        K1: npt.ArrayLike,
        K2: npt.ArrayLike,
        gamma_theta: npt.ArrayLike,
        gamma_d: npt.ArrayLike,
        tau_min: npt.ArrayLike | None = None,
        tau_max: npt.ArrayLike | None = None,
        theta_min: npt.ArrayLike | None = None,
        theta_max: npt.ArrayLike | None = None,
        tau_d_max: npt.ArrayLike | None = None,
        freeze_on_saturation: bool = False,
        eta_e_min: float = DEFAULT_ETA_E_MIN,
        predictor_delay: float = 0.0,
        vehicle: str = "",
        source: str = "",
    ) -> None:
        """Validate and store; diagonal gains and bounds accept a scalar (all axes) or a vector.

        Raises:
            ConfigError: naming the source (if any), the field, what was expected and what was
                given.
        """
        err = _Errors(source)
        M_arr = _matrix(M, err, "M")
        if not np.allclose(M_arr, M_arr.T, rtol=1e-9, atol=1e-12):
            err.fail("M", "a symmetric 6x6 matrix", np.round(M_arr, 6).tolist())
        M_arr = 0.5 * (M_arr + M_arr.T)
        if not bool((np.linalg.eigvalsh(M_arr) > 0).all()):
            err.fail("M", "a positive definite matrix (all eigenvalues > 0)",
                     f"eigenvalues {np.round(np.linalg.eigvalsh(M_arr), 6).tolist()}")  # fmt: skip
        K1_arr = _diagonal(K1, 6, err, "K1", positive=True)
        K2_arr = _diagonal(K2, 6, err, "K2", positive=True)
        gt_arr = _diagonal(gamma_theta, 12, err, "gamma_theta", positive=False)
        gd_arr = _diagonal(gamma_d, 6, err, "gamma_d", positive=False)

        if (tau_min is None) != (tau_max is None):
            err.fail("tau_min" if tau_min is None else "tau_max",
                     "tau_min and tau_max together (or neither)", "only one")  # fmt: skip
        tmin = tmax = None
        if tau_min is not None and tau_max is not None:
            tmin = _bound(tau_min, 6, err, "tau_min")
            tmax = _bound(tau_max, 6, err, "tau_max")
            if not bool((tmin < tmax).all()):
                err.fail("tau_max", f"tau_max > tau_min = {tmin.tolist()} on every axis",
                         tmax.tolist())  # fmt: skip
        th_min = None if theta_min is None else _bound(theta_min, 12, err, "theta_min")
        th_max = None if theta_max is None else _bound(theta_max, 12, err, "theta_max")
        if th_min is not None and th_max is not None and not bool((th_min <= th_max).all()):
            err.fail("theta_max", f"theta_max >= theta_min = {th_min.tolist()}", th_max.tolist())
        td_max = None
        if tau_d_max is not None:
            td_max = _bound(tau_d_max, 6, err, "tau_d_max")
            if not bool((td_max >= 0).all()):
                err.fail("tau_d_max", "values >= 0 (|tau_d_hat_i| <= tau_d_max_i)", td_max.tolist())
        if not isinstance(freeze_on_saturation, bool | np.bool_):
            err.fail("freeze_on_saturation", "true or false", repr(freeze_on_saturation))
        freeze = bool(freeze_on_saturation)
        if freeze and tmin is None:
            err.fail(
                "freeze_on_saturation",
                "tau limits (tau_min/tau_max or tau_limits) to freeze on",
                "no tau limits",
            )
        if (isinstance(eta_e_min, bool) or not isinstance(eta_e_min, int | float)
                or not 0.0 < float(eta_e_min) < 1.0):  # fmt: skip
            err.fail("eta_e_min", "a number with 0 < eta_e_min < 1", repr(eta_e_min))
        if (isinstance(predictor_delay, bool) or not isinstance(predictor_delay, int | float)
                or not 0.0 <= float(predictor_delay) <= MAX_PREDICTOR_DELAY_S):  # fmt: skip
            err.fail("predictor_delay", f"a delay in [0, {MAX_PREDICTOR_DELAY_S:g}] s",
                     repr(predictor_delay))  # fmt: skip

        for arr in (M_arr, K1_arr, K2_arr, gt_arr, gd_arr, tmin, tmax, th_min, th_max, td_max):
            if arr is not None:
                arr.setflags(write=False)
        # The compiled law's parameters (dp_service.kernel.PARAMETERS): M as its diagonal, the
        # gains, limits and flags, then M's off-diagonal nonzeros (i, j, M_ij).
        off = [(int(i), int(j)) for i, j in zip(*np.nonzero(M_arr), strict=True) if i != j]
        none6, inf12 = np.zeros(6), np.full(12, math.inf)
        parameters = {
            "M_diag": np.diag(M_arr), "K1": K1_arr, "K2": K2_arr, "Gamma_theta": gt_arr,
            "Gamma_d": gd_arr, "tau_min": none6 if tmin is None else tmin,
            "tau_max": none6 if tmax is None else tmax,
            "theta_min": -inf12 if th_min is None else th_min,
            "theta_max": inf12 if th_max is None else th_max,
            "tau_d_max": none6 if td_max is None else td_max, "eta_e_min": float(eta_e_min),
            "limit_tau": float(tmin is not None),
            "limit_estimates": float(th_min is not None or th_max is not None),
            "limit_tau_d": float(td_max is not None), "freeze": float(freeze),
        }  # fmt: skip
        P = np.empty(PARAMETERS.size + len(off))
        for name in PARAMETERS.names():
            P[PARAMETERS[name]] = parameters[name]
        P[PARAMETERS.size :] = [float(M_arr[i, j]) for i, j in off]
        off_arr = np.array(off, dtype=np.int64).reshape(-1, 2)
        for a in (P, off_arr):
            a.setflags(write=False)
        values: dict[str, Any] = {
            "M": M_arr, "K1": K1_arr, "K2": K2_arr, "gamma_theta": gt_arr, "gamma_d": gd_arr,
            "tau_min": tmin, "tau_max": tmax, "theta_min": th_min, "theta_max": th_max,
            "tau_d_max": td_max, "freeze_on_saturation": freeze, "eta_e_min": float(eta_e_min),
            "predictor_delay": float(predictor_delay), "vehicle": str(vehicle),
            "source": str(source), "_kernel": (P, off_arr),
        }  # fmt: skip
        for k, v in values.items():
            object.__setattr__(self, k, v)

    def __reduce__(self) -> tuple[partial[ControllerConfig], tuple[()]]:
        """Pickle through the constructor, so a copy is validated and read-only too."""
        names = ("M", "K1", "K2", "gamma_theta", "gamma_d", "tau_min", "tau_max", "theta_min",
                 "theta_max", "tau_d_max", "freeze_on_saturation", "eta_e_min",
                 "predictor_delay", "vehicle", "source")  # fmt: skip
        return (partial(ControllerConfig, **{k: getattr(self, k) for k in names}), ())

    @property
    def has_guards(self) -> bool:
        """True when saturation or projection is configured (eta_e_min is always in force)."""
        return (self.tau_min is not None or self.theta_min is not None
                or self.theta_max is not None or self.tau_d_max is not None)  # fmt: skip

    @classmethod
    def from_toml(
        cls, path: str | Path, *, vehicle: VehicleParams | str | Path | None = None
    ) -> ControllerConfig:
        """Read a controller config file (layout: ``dp_service/configs/bluerov2_heavy.toml``).

        Args:
            path: the TOML file.
            vehicle: overrides the file's ``vehicle`` key: a VehicleParams, a built-in vehicle
                name or a vehicle file path (relative to the working directory). M and
                ``tau_limits = "vehicle"`` then come from it; an explicit ``M`` in the file still
                wins for M.

        Raises:
            ConfigError: naming the file, the field, what was expected and what was given.
        """
        p = Path(path)
        data = load_toml(p, "controller config file")
        src = str(p)
        _no_unknown_keys(data, _TOP_KEYS, src, "")
        params = _resolve_vehicle(data, p, vehicle)

        if "M" in data:
            M: Any = data["M"]
        elif params is not None:
            M = params.M
        else:
            msg = f"{src}: vehicle: missing (expected a vehicle name or file, or an explicit 6x6 M)"
            raise ConfigError(msg)

        gains = _table(data, "gains", src, required=True)
        _no_unknown_keys(gains, _GAIN_KEYS, src, "gains")
        for k in sorted(_GAIN_KEYS):
            if k not in gains:
                msg = f"{src}: [gains] {k}: missing (expected a number or a list)"
                raise ConfigError(msg)

        guards = _table(data, "guards", src, required=False)
        _no_unknown_keys(guards, _GUARD_KEYS, src, "guards")
        tau_min, tau_max = guards.get("tau_min"), guards.get("tau_max")
        limits = guards.get("tau_limits")
        if limits is not None:
            if limits not in ("vehicle", "none"):
                msg = f"{src}: [guards] tau_limits: expected 'vehicle' or 'none', got {limits!r}"
                raise ConfigError(msg)
            if tau_min is not None or tau_max is not None:
                msg = (f"{src}: [guards] tau_limits: expected either tau_limits or "
                       f"tau_min/tau_max, got both (tau_limits = {limits!r})")  # fmt: skip
                raise ConfigError(msg)
            if limits == "vehicle":
                if params is None:
                    msg = (f"{src}: [guards] tau_limits: expected a vehicle to take the limits "
                           "from, got none")  # fmt: skip
                    raise ConfigError(msg)
                tau_min, tau_max = params.tau_min, params.tau_max
        return cls(
            M=M,
            K1=gains["K1"],
            K2=gains["K2"],
            gamma_theta=gains["gamma_theta"],
            gamma_d=gains["gamma_d"],
            tau_min=tau_min,
            tau_max=tau_max,
            theta_min=guards.get("theta_min"),
            theta_max=guards.get("theta_max"),
            tau_d_max=guards.get("tau_d_max"),
            freeze_on_saturation=guards.get("freeze_on_saturation", False),
            eta_e_min=guards.get("eta_e_min", DEFAULT_ETA_E_MIN),
            predictor_delay=guards.get("predictor_delay", 0.0),
            vehicle="" if "M" in data or params is None else (params.path or params.name),
            source=src,
        )


class _Errors:
    """Builds ConfigError messages: '<source>: <field>: expected <what>, got <value>'."""

    def __init__(self, source: str) -> None:
        self.source = source

    def label(self, name: str) -> str:
        if self.source:
            return f"{self.source}: {_TOML_LABELS.get(name, name)}"
        return f"ControllerConfig: {name}"

    def fail(self, name: str, expected: str, got: object) -> NoReturn:
        msg = f"{self.label(name)}: expected {expected}, got {got}"
        raise ConfigError(msg)


def _not_numeric(x: object) -> bool:
    """True for a bool or str anywhere in x (numpy would silently turn True into 1.0)."""
    if isinstance(x, list | tuple):
        return any(_not_numeric(v) for v in x)
    return isinstance(x, bool | str)


def _array(x: object, err: _Errors, name: str, what: str) -> npt.NDArray[np.float64]:
    if _not_numeric(x):
        err.fail(name, what, repr(x))
    try:
        return np.array(x, dtype=np.float64)
    except (TypeError, ValueError):
        err.fail(name, what, repr(x))


def _matrix(x: object, err: _Errors, name: str) -> Mat6:
    arr = _array(x, err, name, "a 6x6 matrix of numbers")
    if arr.shape != (6, 6) or not np.isfinite(arr).all():
        err.fail(name, "a 6x6 matrix of finite numbers",
                 f"shape {arr.shape}: {arr.tolist()!r:.200}")  # fmt: skip
    return arr


def _diagonal(x: object, n: int, err: _Errors, name: str, *, positive: bool) -> Vec:
    what = f"a number or a list of {n} numbers"
    arr = _array(x, err, name, what)
    if arr.shape == ():
        arr = np.full(n, float(arr))
    if arr.shape != (n,) or not np.isfinite(arr).all():
        err.fail(name, f"{what} (finite)", arr.tolist())
    if positive and not bool((arr > 0).all()):
        err.fail(name, "values > 0", arr.tolist())
    if not positive and not bool((arr >= 0).all()):
        err.fail(name, "values >= 0", arr.tolist())
    return arr


def _bound(x: object, n: int, err: _Errors, name: str) -> Vec:
    """A bound vector: a scalar or n numbers; +-inf allowed (no bound on that axis), NaN not."""
    what = f"a number or a list of {n} numbers"
    arr = _array(x, err, name, what)
    if arr.shape == ():
        arr = np.full(n, float(arr))
    if arr.shape != (n,) or np.isnan(arr).any():
        err.fail(name, f"{what} (no NaN)", arr.tolist())
    return arr


def _table(data: dict[str, Any], key: str, src: str, *, required: bool) -> dict[str, Any]:
    if key not in data:
        if required:
            msg = f"{src}: [{key}]: missing table"
            raise ConfigError(msg)
        return {}
    t = data[key]
    if not isinstance(t, dict):
        msg = f"{src}: [{key}]: expected a table, got {type(t).__name__} {t!r:.80}"
        raise ConfigError(msg)
    return t


def _no_unknown_keys(data: dict[str, Any], known: set[str], src: str, table: str) -> None:
    unknown = sorted(set(data) - known)
    if unknown:
        where = f"[{table}] " if table else ""
        msg = (f"{src}: {where}{unknown[0]}: unknown key "
               f"(expected one of {', '.join(sorted(known))})")  # fmt: skip
        raise ConfigError(msg)


def _resolve_vehicle(
    data: dict[str, Any], toml_path: Path, override: VehicleParams | str | Path | None
) -> VehicleParams | None:
    """The vehicle the config refers to: the override, or the file's ``vehicle`` key, or None."""
    if isinstance(override, VehicleParams):
        return override
    src = str(toml_path)
    if override is not None:
        where, target = "vehicle (from_toml argument)", vehicle_path(override)
    elif "vehicle" in data:
        name = data["vehicle"]
        if not isinstance(name, str) or not name:
            msg = (f"{src}: vehicle: expected a built-in vehicle name "
                   f"({', '.join(BUILTIN_VEHICLES)}) or a path relative to this file, "
                   f"got {name!r}")  # fmt: skip
            raise ConfigError(msg)
        where = "vehicle"
        target = vehicle_path(name) if name in BUILTIN_VEHICLES else toml_path.parent / name
    else:
        return None
    try:
        return load_vehicle(target)
    except ConfigError as e:
        msg = f"{src}: {where}: {e}"
        raise ConfigError(msg) from None
