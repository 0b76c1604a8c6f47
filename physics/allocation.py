"""Control allocation: a body wrench tau -> thruster forces f within their limits.

Solves B f = tau (B the 6 x n configuration matrix, ``physics.effectiveness``) for forces
f_min <= f <= f_max, N along each thruster's direction e_i. Two paths:

1. Fast path: the minimum-norm solution f = B+ tau (the unconstrained least-squares allocation
   of Fossen 2021's control-allocation chapter) when it is inside the limits. Exact, and the
   smallest forces that give tau.
2. Constrained path, when B+ tau leaves the limits: a prioritised (lexicographic) bounded least
   squares. With ``priority = (P_1, P_2, ...)`` (groups of wrench axes, default attitude
   (K, M, N), then depth Z, then surge and sway (X, Y)), level k minimises
   ||W_k (B_k f - tau_k)||^2 over the limits while keeping the wrench of every earlier level at
   the best value it reached; a final level picks the minimum-norm forces among those giving that
   wrench. Level k can never make an earlier level worse: a request with an unreachable surge and
   a modest yaw keeps its yaw exact. Each level is a small strictly convex QP solved by a primal
   active-set method on the box (Nocedal & Wright 2006, Alg. 16.3), equality constraints for the
   earlier levels kept in the working set. A request that the thrusters can meet is met
   whichever path is taken (to ~1e-9 N, the levels' 1e-12 regularisation); no force ever leaves
   its limits.

The result reports what could not be achieved (``tau_error = tau - B f``), so the adaptive law can
stop integrating on saturated actuators (PX4 control_allocator reports the same).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from interfaces.arrays import Vec, Vec6, as_vector
from interfaces.errors import ConfigError
from physics.effectiveness import Effectiveness
from physics.vehicle import VehicleParams

__all__ = [
    "AXES",
    "DEFAULT_PRIORITY",
    "AllocationResult",
    "Allocator",
    "allocate",
]

AXES = ("X", "Y", "Z", "K", "M", "N")
"""Wrench components by index: body-frame forces (N) then moments about the CO (N m)."""

DEFAULT_PRIORITY: tuple[tuple[int, ...], ...] = ((3, 4, 5), (2,), (0, 1))
"""Attitude torques (K, M, N) first, then depth (Z), then surge and sway (X, Y).

Losing attitude is what makes a DP run fail (and roll and pitch are the only axes the vehicle
cannot ride out on its restoring moment), depth comes next because the vertical thrusters share
roll and pitch with it, and a surge or sway shortfall only slows the approach to the setpoint.
The priority is strict, so a higher level may use a lower level's axes: asked for more heave
than there is with a given pitch, it surges at full thrust, because the horizontal thrusters'
pitch moment (they sit 8.5 cm below the CO) frees the vertical ones for heave.
"""

_REG = 1e-12
"""Tikhonov term of each priority level, relative to ||W_k B_k||^2: makes the level's QP strictly
convex (unique forces) while moving its achieved wrench by a relative ~1e-12 only."""
_MAX_ITER = 64
"""Active-set iterations per level; a few are typical (n = 8 thrusters)."""


@dataclass(frozen=True, slots=True)
class AllocationResult:
    """What the thrusters give for one requested wrench (arrays read-only).

    Attributes:
        forces: f (n,), N along each thruster's direction e_i; always f_min <= f <= f_max.
        tau_achieved: B f (6,), body frame at the CO, N and N m.
        saturated: (n,) bool, True where a force sits on one of its limits.
        tau_error: tau - tau_achieved (6,): the part of the request the thrusters could not give.
        constrained: True when B+ tau left the limits and the prioritised solution was used.
    """

    forces: Vec
    tau_achieved: Vec6
    saturated: npt.NDArray[np.bool_]
    tau_error: Vec6
    constrained: bool


@dataclass(frozen=True, slots=True)
class _Level:
    rows: npt.NDArray[np.intp]  # wrench axes of this level
    w: Vec  # their weights
    H: npt.NDArray[np.float64]  # (W B_k)^T (W B_k) + reg I, n x n
    A_t: npt.NDArray[np.float64]  # (W B_k)^T, n x len(rows)
    E: npt.NDArray[np.float64]  # rows of B of the earlier levels, m x n


@dataclass(frozen=True, slots=True)
class Allocator:
    """Everything ``allocate`` needs for one thruster layout, computed once (read-only arrays).

    Attributes:
        B: configuration matrix (6, n), rank 6.
        f_min, f_max: force limits (n,), N along e_i, f_min < f_max.
        weights: (6,) > 0, relative weights of the axes inside one priority level (the levels
            themselves are strict: any amount of a higher level beats any amount of a lower one).
        priority: groups of axis indices (0..5 = X, Y, Z, K, M, N), highest priority first; every
            axis exactly once.
        B_pinv: B+ (n, 6) (derived).
    """

    B: npt.NDArray[np.float64]
    f_min: Vec
    f_max: Vec
    weights: Vec6 = field(default_factory=lambda: np.ones(6))
    priority: tuple[tuple[int, ...], ...] = DEFAULT_PRIORITY
    B_pinv: npt.NDArray[np.float64] = field(init=False, repr=False)
    _levels: tuple[_Level, ...] = field(init=False, repr=False)
    _sat_tol: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        eff = Effectiveness.from_matrix(self.B)
        n = eff.n_thrusters
        f_min = as_vector(self.f_min, n, "f_min")
        f_max = as_vector(self.f_max, n, "f_max")
        if not (f_min < f_max).all():
            bad = np.flatnonzero(~(f_min < f_max)).tolist()
            msg = (f"f_min, f_max: expected f_min < f_max for every thruster, got thrusters {bad} "
                   f"with {f_min[bad].tolist()} >= {f_max[bad].tolist()}")  # fmt: skip
            raise ConfigError(msg)
        weights = as_vector(self.weights, 6, "weights")
        if not (weights > 0).all():
            msg = f"weights: expected six values > 0, got {weights.tolist()}"
            raise ConfigError(msg)
        priority = tuple(tuple(int(a) for a in level) for level in self.priority)
        flat = sorted(a for level in priority for a in level)
        if flat != list(range(6)) or any(not level for level in priority):
            msg = (f"priority: expected non-empty groups holding each axis 0..5 exactly once, "
                   f"got {priority!r}")  # fmt: skip
            raise ConfigError(msg)
        levels = []
        for k, level in enumerate(priority):
            rows = np.array(level, dtype=np.intp)
            earlier = np.array([a for lv in priority[:k] for a in lv], dtype=np.intp)
            w = weights[rows]
            A = w[:, None] * eff.B[rows]
            H = A.T @ A
            H += _REG * float(np.linalg.norm(A, 2)) ** 2 * np.eye(n)
            levels.append(_Level(rows=rows, w=w, H=H, A_t=A.T.copy(), E=eff.B[earlier].copy()))
        for a in (f_min, f_max, weights):
            a.setflags(write=False)
        object.__setattr__(self, "B", eff.B)
        object.__setattr__(self, "f_min", f_min)
        object.__setattr__(self, "f_max", f_max)
        object.__setattr__(self, "weights", weights)
        object.__setattr__(self, "priority", priority)
        object.__setattr__(self, "B_pinv", eff.B_pinv)
        object.__setattr__(self, "_levels", tuple(levels))
        scale = max(1.0, float(np.abs(f_min).max()), float(np.abs(f_max).max()))
        object.__setattr__(self, "_sat_tol", 1e-9 * scale)

    @property
    def n_thrusters(self) -> int:
        """Number of thrusters n."""
        return int(self.B.shape[1])

    @classmethod
    def from_effectiveness(
        cls,
        eff: Effectiveness,
        f_min: npt.ArrayLike,
        f_max: npt.ArrayLike,
        *,
        weights: npt.ArrayLike | None = None,
        priority: Sequence[Sequence[int]] = DEFAULT_PRIORITY,
    ) -> Allocator:
        """An allocator for ``eff.B`` with per-thruster limits f_min, f_max (n,), N."""
        return cls(B=eff.B, f_min=np.asarray(f_min, dtype=np.float64),
                   f_max=np.asarray(f_max, dtype=np.float64),
                   weights=np.ones(6) if weights is None else np.asarray(weights, dtype=np.float64),
                   priority=tuple(tuple(level) for level in priority))  # fmt: skip

    @classmethod
    def from_vehicle(
        cls,
        vehicle: VehicleParams,
        *,
        f_min: npt.ArrayLike | None = None,
        f_max: npt.ArrayLike | None = None,
        weights: npt.ArrayLike | None = None,
        priority: Sequence[Sequence[int]] = DEFAULT_PRIORITY,
    ) -> Allocator:
        """An allocator for a vehicle's thrusters; limits default to each thruster's f_min/f_max.

        Pass ``f_min``/``f_max`` when the actuator path changes them (for ArduSub see
        ``bridge.ardusub.Mixer.force_limits``).

        Raises:
            ConfigError: the vehicle has no thrusters, or a limit/weight/priority is invalid.
        """
        if not vehicle.thrusters:
            where = vehicle.path or vehicle.name
            msg = f"{where}: [thrusters]: expected a thruster layout for allocation, got none"
            raise ConfigError(msg)
        lo = [t.f_min for t in vehicle.thrusters] if f_min is None else f_min
        hi = [t.f_max for t in vehicle.thrusters] if f_max is None else f_max
        return cls(B=vehicle.B_config, f_min=np.asarray(lo, dtype=np.float64),
                   f_max=np.asarray(hi, dtype=np.float64),
                   weights=np.ones(6) if weights is None else np.asarray(weights, dtype=np.float64),
                   priority=tuple(tuple(level) for level in priority))  # fmt: skip


def allocate(tau: npt.ArrayLike, alloc: Allocator) -> AllocationResult:
    """Thruster forces for the body wrench ``tau`` (6,) = [X, Y, Z, K, M, N], N and N m.

    Pure: reads ``tau`` and ``alloc``, returns new arrays. See the module docstring for the
    two paths and the priority used when tau cannot be met.

    Raises:
        ValueError: ``tau`` is not six finite numbers.
    """
    tau_v = as_vector(tau, 6, "tau")
    f = alloc.B_pinv @ tau_v
    constrained = not bool(((f >= alloc.f_min) & (f <= alloc.f_max)).all())
    if constrained:
        f = _prioritised(tau_v, alloc)
    tau_achieved = alloc.B @ f
    saturated = (f >= alloc.f_max - alloc._sat_tol) | (f <= alloc.f_min + alloc._sat_tol)
    tau_error = tau_v - tau_achieved
    for a in (f, tau_achieved, saturated, tau_error):
        a.setflags(write=False)
    return AllocationResult(forces=f, tau_achieved=tau_achieved, saturated=saturated,
                            tau_error=tau_error, constrained=constrained)  # fmt: skip


def _prioritised(tau: Vec6, alloc: Allocator) -> Vec:
    """The lexicographic bounded least-squares forces (module docstring, path 2)."""
    lb, ub = alloc.f_min, alloc.f_max
    x = np.clip(alloc.B_pinv @ tau, lb, ub)
    lower = x <= lb
    upper = x >= ub
    for level in alloc._levels:
        c = -level.A_t @ (level.w * tau[level.rows])
        x, lower, upper = _box_qp(level.H, c, level.E, x, lb, ub, lower, upper)
    # Minimum-norm forces among those giving the wrench the levels settled on.
    n = x.size
    x, _, _ = _box_qp(np.eye(n), np.zeros(n), alloc.B, x, lb, ub, lower, upper)
    return np.clip(x, lb, ub)


def _box_qp(
    H: npt.NDArray[np.float64],
    c: Vec,
    E: npt.NDArray[np.float64],
    x0: Vec,
    lb: Vec,
    ub: Vec,
    lower0: npt.NDArray[np.bool_],
    upper0: npt.NDArray[np.bool_],
) -> tuple[Vec, npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """min 1/2 x^T H x + c^T x  s.t.  E x = E x0,  lb <= x <= ub  (H positive definite).

    Primal active set (Nocedal & Wright 2006, Alg. 16.3) from the feasible point x0. The working
    set is the rows of E plus the bounds in ``lower``/``upper`` (variables held at lb/ub); it is
    kept linearly independent (a bound joins only when it blocks a step with E p = 0), so the
    KKT systems are non-singular and the multipliers unique. Returns x and the final working set.
    """
    x = x0.copy()
    lower = lower0.copy()
    upper = upper0.copy()
    n = x.size
    m = E.shape[0]
    fixed = lower | upper
    if m and fixed.any():
        nfix = int(fixed.sum())
        if nfix > n - m or np.linalg.matrix_rank(E[:, ~fixed]) < m:
            lower[:] = False  # warm start incompatible with the equality rows: start from E alone
            upper[:] = False
    g_tol = 1e-10 * max(1.0, float(np.abs(H @ x + c).max()))
    p_tol = 1e-12 * max(1.0, float(np.abs(lb).max()), float(np.abs(ub).max()))
    K = np.zeros((n + m, n + m))
    for _ in range(_MAX_ITER):
        fixed = lower | upper
        F = np.flatnonzero(~fixed)
        nf = F.size
        k = nf + m
        Kv = K[:k, :k]
        Kv[:nf, :nf] = H[F[:, None], F]
        Kv[:nf, nf:] = E[:, F].T
        Kv[nf:, :nf] = E[:, F]
        Kv[nf:, nf:] = 0.0
        rhs = np.zeros(k)
        rhs[:nf] = -(H[F] @ x + c[F])
        sol = np.linalg.solve(Kv, rhs)
        p = sol[:nf]
        mu = sol[nf:]
        # Ratio test: the longest step alpha <= 1 along p that stays within the box. Components
        # at rounding level are no step at all (else a bound could join with E_F losing rank).
        xF = x[F]
        up = p > p_tol
        down = p < -p_tol
        alpha, j, to_upper = 1.0, -1, False
        if up.any():
            room = (ub[F][up] - xF[up]) / p[up]
            a = int(np.argmin(room))
            if room[a] < alpha:
                alpha, j, to_upper = max(float(room[a]), 0.0), int(np.flatnonzero(up)[a]), True
        if down.any():
            room = (lb[F][down] - xF[down]) / p[down]
            a = int(np.argmin(room))
            if room[a] < alpha:
                alpha, j, to_upper = max(float(room[a]), 0.0), int(np.flatnonzero(down)[a]), False
        p = np.where(up | down, p, 0.0)
        x[F] = xF + alpha * p
        if j >= 0:
            i = F[j]
            if to_upper:
                upper[i] = True
                x[i] = ub[i]
            else:
                lower[i] = True
                x[i] = lb[i]
            continue
        if not fixed.any():
            break
        # At the minimiser on the working set: check the bounds' multipliers (KKT).
        r = H @ x + c
        if m:
            r += E.T @ mu
        lam = np.where(upper, -r, r)
        lam[~fixed] = np.inf
        i = int(np.argmin(lam))
        if lam[i] >= -g_tol:
            break
        lower[i] = False
        upper[i] = False
    return x, lower, upper
