"""The inverse of ArduSub's VECTORED_6DOF mixer and the T200 curve: pilot inputs for wanted
thrusts (``bridge.ardusub`` is the mixer forwards).

The mixer has 6 inputs for 8 motors: per group 3 inputs drive 4 motors, so only thrusts in the
mixer's range are reachable (for VECTORED_6DOF, out_1 + out_2 + out_3 + out_4 = 0 and
out_5 - out_6 - out_7 + out_8 = 0). ``pilot_inputs_for_thrusts`` finds the inputs whose thrusts
are closest (least squares, N) to any requested ones and reports the residual. Those two missing
output patterns are, force for force, the null space of the Heavy's B (they make no wrench), so
``realizable_forces`` first moves allocated forces along it to a reachable set with the same
wrench; the bridge's chain is allocate -> realizable_forces -> pilot_inputs_for_thrusts.
``PilotInverse`` holds everything of that chain that depends only on the frame, the curve and
the geometry, computed once, with the per-wrench steps in plain floats (the bridge's hot path).
"""

from __future__ import annotations

import itertools
import math
from bisect import bisect_left, bisect_right
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from bridge import pilot_kernel
from bridge.ardusub import (
    _DEFAULT_MIXER,
    PWM_RANGE,
    Mixer,
    _mix,
    motor_pwm,
)
from interfaces.arrays import Vec, Vec6, as_matrix, as_vector
from physics.t200 import PWM_NEUTRAL, T200Curve

__all__ = [
    "PilotInverse",
    "PilotSolution",
    "pilot_inputs_for_thrusts",
    "realizable_forces",
]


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

    A one-off convenience: it builds a ``PilotInverse`` (which checks B d = 0) on every call;
    a caller with a fixed frame, curve and geometry keeps one and calls its method.

    Args:
        f: (n,) forces along each e_i, N (e.g. ``allocate(...).forces``).
        curve: the T200 curve at the supply voltage.
        B: (6, n) configuration matrix, to check that the shifts change no wrench.
        mixer: the frame (default: VECTORED_6DOF with the BlueROV2 Heavy sense).

    Raises:
        ValueError: f or B of the wrong shape, or a group's missing pattern is not in the null
            space of B (the shift would change the wrench).
    """
    return PilotInverse(curve, B, mixer=mixer).realizable_forces(f)


class _ShiftGroup(NamedTuple):
    """One mixer group with a missing output pattern, as plain floats (``PilotInverse``)."""

    motors: tuple[int, ...]
    normal: tuple[float, ...]  # n_i, non-zero entries only matter
    sense: tuple[float, ...]
    d: tuple[float, ...]  # sense_i n_i: the force pattern B maps to 0


class PilotInverse:
    """The inverse of one frame for one T200 curve and geometry, precomputed for the hot path.

    Everything the inverse needs that does not depend on the forces is done here once: the
    check that each group's missing pattern d = sense * n makes no wrench (B d = 0), the T200
    curve as plain-float tables against motor output, the pseudo-inverses of the factors and
    of the mixer's left null space. The per-wrench methods then work on plain floats (numpy's
    per-call overhead dominates arrays of 4 and 8) and give what ``realizable_forces`` and
    ``pilot_inputs_for_thrusts`` give (to ~1e-12; tests pin both against the former
    array implementation). Pure; immutable after construction but for a memo of the maps for
    motors asked for 0 N, filled as such sets are met (each the same whenever computed).

    Args:
        curve: the T200 curve at the supply voltage.
        B: (6, n) configuration matrix of the motors, in the mixer's order.
        mixer: the frame (default: VECTORED_6DOF with the BlueROV2 Heavy sense).

    Raises:
        ValueError: B of the wrong shape, or a group's missing pattern is not in the null
            space of B (shifting along it would change the wrench).
    """

    __slots__ = ("_B", "_cand", "_curve", "_db", "_db_slope", "_f_range", "_fac", "_fac_pinv",
                 "_groups", "_idle_cache", "_left_null", "_mixer", "_n", "_neg", "_pos",
                 "_pwm_neg", "_pwm_pos", "_sense", "_t_range", "_table")  # fmt: skip

    def __init__(self, curve: T200Curve, B: npt.ArrayLike, *, mixer: Mixer | None = None) -> None:
        m = mixer if mixer is not None else _DEFAULT_MIXER
        n = m.n_motors
        Bm = as_matrix(B, (6, n), "B")
        Bm.setflags(write=False)
        scale = 1e-9 * max(1.0, float(np.abs(Bm).max()))
        groups = []
        for grp in m._groups:
            if grp.normal is None:
                continue
            d = np.zeros(n)
            d[grp.motors] = m.sense[grp.motors] * grp.normal
            if float(np.linalg.norm(Bm @ d)) > scale:
                msg = (f"B: the mixer's missing pattern on motors {(grp.motors + 1).tolist()} "
                       f"gives the wrench {np.round(Bm @ d, 6).tolist()}, not 0: shifting along "
                       "it would change the wrench (wrong motor order or geometry?)")  # fmt: skip
                raise ValueError(msg)
            groups.append(
                _ShiftGroup(
                    motors=tuple(int(i) for i in grp.motors),
                    normal=tuple(grp.normal.tolist()),
                    sense=tuple(m.sense[grp.motors].tolist()),
                    d=tuple(d[grp.motors].tolist()),
                )
            )
        table = _Table.of(curve)
        t, o = table.t.tolist(), table.o.tolist()
        zero = [k for k, v in enumerate(t) if v == 0.0]
        self._mixer, self._curve, self._B, self._n = m, curve, Bm, n
        self._groups = tuple(groups)
        self._neg = _Piecewise(t[: zero[0] + 1], o[: zero[0] + 1])  # thrust < 0 -> output
        self._pos = _Piecewise(t[zero[-1] :], o[zero[-1] :])  # thrust > 0 -> output
        self._db = table.db
        self._t_range = (t[0], t[-1])
        self._cand = tuple(sorted(set(t)))  # thrusts where the inverse changes piece (or jumps)
        # force_to_pwm's own tables (PWM, us), so that exact_inputs lands on its values
        lo, hi = curve.deadband
        n_lo = int(np.searchsorted(curve.pwm, lo))
        n_hi = int(np.searchsorted(curve.pwm, hi))
        self._pwm_neg = _Piecewise(curve.force[: n_lo + 1].tolist(), curve.pwm[: n_lo + 1].tolist())
        self._pwm_pos = _Piecewise(curve.force[n_hi:].tolist(), curve.pwm[n_hi:].tolist())
        self._f_range = (curve.f_min, curve.f_max)
        self._sense = tuple(m.sense.tolist())
        self._fac = m.factors
        self._fac_pinv = np.linalg.pinv(m.factors)
        U, _, _ = np.linalg.svd(m.factors)
        self._left_null = U[:, 6:]  # (n, n - 6): output patterns the six inputs cannot make
        # per set of idle motors (0 N asked), filled as met (a memo: the same maps whenever
        # computed): the least-squares map from the busy motors' outputs to the idle ones'
        # that keeps o in the mixer's range (N^T o = 0)
        self._idle_cache: dict[
            tuple[bool, ...],
            tuple[npt.NDArray[np.bool_], npt.NDArray[np.float64], npt.NDArray[np.float64]],
        ] = {}
        self._table = table
        slopes = np.diff(table.t) / np.diff(table.o)
        self._db_slope = float(slopes[slopes > 0].min())  # the weight of a motor asked for 0 N

    @property
    def mixer(self) -> Mixer:
        """The frame."""
        return self._mixer

    @property
    def curve(self) -> T200Curve:
        """The T200 curve."""
        return self._curve

    def realizable_forces(self, f: npt.ArrayLike) -> Vec:
        """``realizable_forces(f, curve, B, mixer=mixer)`` for this inverse's frame and curve.

        Args:
            f: (n,) forces along each e_i, N.

        Returns:
            (n,) read-only forces, N: f moved along each group's missing pattern.

        Raises:
            ValueError: f is not n finite numbers.
        """
        fv = as_vector(f, self._n, "f")
        out = fv.tolist()
        for grp in self._groups:
            w = [s * out[i] for s, i in zip(grp.sense, grp.motors, strict=True)]
            z = self._balance(w, grp.normal)
            for i, di in zip(grp.motors, grp.d, strict=True):
                out[i] += z * di
        res = np.array(out)
        res.setflags(write=False)
        return res

    def exact_inputs(self, f: npt.ArrayLike) -> Vec6 | None:
        """The pilot inputs (6,) giving forces ``f`` (n,) exactly, when the mixer can, else None.

        The fast path of ``pilot_inputs_for_thrusts`` for thrusts it can meet exactly (what
        ``realizable_forces`` returns unless a thruster saturates): each motor's output is the
        T200 curve's inverse, o_i = (PWM(sense_i f_i) - 1500) / 400 (``T200Curve.force_to_pwm``;
        a motor asked for 0 N in its dead band, as near 1500 us as the others allow), and the
        inputs u = factors+ o reproduce them when o is in the mixer's range. The same thrusts as
        ``pilot_inputs_for_thrusts`` (idle motors may sit elsewhere in the dead band); None
        defers every other case to it.
        """
        fl = as_vector(f, self._n, "f").tolist()
        f_lo, f_hi = self._f_range
        o = [0.0] * self._n
        idle = [False] * self._n
        for i, (s, fi) in enumerate(zip(self._sense, fl, strict=True)):
            w = s * fi  # T200 thrust motor i must give
            if not f_lo <= w <= f_hi:
                return None
            if -1e-9 < w < 1e-9:  # 0 N, up to the allocation's rounding
                idle[i] = True
            elif w < 0.0:
                o[i] = (self._pwm_neg(w) - PWM_NEUTRAL) / PWM_RANGE
            else:
                o[i] = (self._pwm_pos(w) - PWM_NEUTRAL) / PWM_RANGE
        ov = np.array(o)
        if any(idle):
            # A motor asked for 0 N may sit anywhere in the dead band: the outputs nearest 1500
            # that put o in the mixer's range (left null space N: N^T o = 0), if inside it.
            mask, P, N_busy = self._idle_maps(tuple(idle))
            ov[mask] = P @ -(N_busy @ ov[~mask])
            lo, hi = self._db
            oi = ov[mask]
            if not ((oi >= lo) & (oi <= hi)).all():
                return None
        u: Vec6 = self._fac_pinv @ ov
        if np.abs(u).max() > 1.0 or np.abs(self._fac @ u - ov).max() > 1e-9:
            return None
        return u

    def pilot_inputs(self, f: npt.ArrayLike) -> Vec6:
        """The pilot inputs (6,) for forces ``f`` (n,): ``exact_inputs``, else the least squares
        of ``pilot_inputs_for_thrusts``."""
        u = self.exact_inputs(f)
        if u is None:
            u = pilot_inputs_for_thrusts(f, self._curve, mixer=self._mixer).inputs
        return u

    def nearest_inputs(self, f: npt.ArrayLike) -> Vec6:
        """Pilot inputs (6,) whose thrusts are near forces ``f`` (n,) the mixer cannot make
        exactly: a bounded local least squares (no global search).

        Per group with a missing pattern n, Gauss-Newton on the cost of
        ``pilot_inputs_for_thrusts``, sum_i (T200(o_i) - w_i)^2 over n . o = 0, |o_i| <= 1
        (w_i = sense_i f_i): each step linearises the curve at the current outputs,
        T(o) ~ T(o_k) + beta_i (o - o_k), and solves

            o = argmin sum_i beta_i^2 dist(o_i, [a_i, b_i])^2  s.t.  n . o = 0,  |o_i| <= 1

        ([a_i, b_i] the outputs the linearisation says give w_i; the first step starts from
        those that give each w_i on its own, T200^-1(w_i), clipped to the curve's range), a
        projection with one multiplier found by bisection; a step is kept only while it lowers
        the cost, at most 1 + ``pilot_kernel.GAUSS_NEWTON`` of them
        (``bridge.pilot_kernel.nearest_outputs``). Then u = factors+ o on the group's inputs,
        within [-1, 1]. Unlike ``pilot_inputs_for_thrusts`` (the global minimum of the
        non-convex cost by a grid search, 2 to 20 ms) it takes some 20 us, and finds a local
        minimum: on the saturated wrenches of ``bench/bench_bridge.py`` its wrench misses the
        allocation's by about as much (its note gives the figures).

        Raises:
            ValueError: f is not n finite numbers.
        """

        fv = as_vector(f, self._n, "f")
        table = self._table
        u = np.zeros(6)
        for grp in self._mixer._groups:
            w = self._mixer.sense[grp.motors] * fv[grp.motors]
            a, b = table.target(w)
            if grp.normal is None:
                o = np.clip(0.5 * (a + b), -1.0, 1.0)
            else:
                o = np.empty(w.size)
                pilot_kernel.nearest_outputs(np.clip(w, table.t[0], table.t[-1]), grp.normal,
                                             a, b, table.o, table.t, self._db[0], self._db[1],
                                             self._db_slope, o)  # fmt: skip
            u[grp.inputs] = np.clip(grp.F_pinv @ o, -1.0, 1.0)
        u.setflags(write=False)
        return u

    def kernel_arguments(self) -> tuple[Any, ...] | None:
        """The precomputed tables of ``bridge.pilot_kernel.realize_inputs`` (after f and before
        its two output buffers), or None when the groups' shifted motors differ in number."""
        act = [[(i, ni, di) for i, ni, di in zip(g.motors, g.normal, g.d, strict=True)
                if ni != 0.0] for g in self._groups]  # fmt: skip
        if len({len(a) for a in act}) > 1:
            return None

        def c(x: Any, dtype: Any = np.float64) -> Any:
            return np.ascontiguousarray(np.array(x, dtype=dtype))

        def tab(p: _Piecewise) -> tuple[Any, Any, Any]:
            return (c(p._xp), c(p._fp), c(p._slope))

        m = len(act[0]) if act else 0
        groups = c([[i for i, _, _ in a] for a in act], np.int64).reshape(len(act), m)
        normal = c([[ni for _, ni, _ in a] for a in act]).reshape(len(act), m)
        d = c([[di for _, _, di in a] for a in act]).reshape(len(act), m)
        scalars = c([*self._db, *self._t_range, *self._f_range])
        N = self._left_null
        q = N.shape[1]
        maps = np.zeros((1 << self._n, self._n, q))
        for key in range(1, 1 << self._n):
            mask = np.array([bool(key >> i & 1) for i in range(self._n)])
            maps[key, : int(mask.sum())] = self._idle_maps(tuple(mask.tolist()))[1]
        return (groups, normal, d, tab(self._neg), tab(self._pos), tab(self._pwm_neg),
                tab(self._pwm_pos), scalars, c(self._cand), c(self._sense), c(self._fac),
                c(self._fac_pinv), c(N), maps)  # fmt: skip

    def _idle_maps(
        self, key: tuple[bool, ...]
    ) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """For the motors ``key`` asked for 0 N: their mask, pinv(N[idle].T) and N[busy].T."""
        maps = self._idle_cache.get(key)
        if maps is None:
            mask = np.array(key)
            N = self._left_null
            maps = self._idle_cache[key] = (mask, np.linalg.pinv(N[mask].T), N[~mask].T.copy())
        return maps

    def _g(self, z: float, w: list[float], n: tuple[float, ...]) -> tuple[float, float]:
        """Left and right limits of g(z) = n . o(w + z n) (o the outputs giving each thrust)."""
        g_lo = g_hi = 0.0
        neg, pos = self._neg, self._pos
        for wi, ni in zip(w, n, strict=True):
            W = wi + z * ni
            if W < 0.0:
                a = b = neg(W)
            elif W > 0.0:
                a = b = pos(W)
            else:  # 0 N: anywhere in the dead band
                a, b = self._db
            if ni > 0.0:
                g_lo += ni * a
                g_hi += ni * b
            else:
                g_lo += ni * b
                g_hi += ni * a
        return g_lo, g_hi

    def _balance(self, w: list[float], n: tuple[float, ...]) -> float:
        """z with n . o(w + z n) = 0, exactly (o the outputs giving each thrust).

        g(z) = n . o(w + z n) is non-decreasing and piecewise linear between the candidates:
        the z where a motor's thrust crosses a table entry (where g jumps if it crosses 0, its
        output then anywhere in the dead band), the ends [z_lo, z_hi] of the range where every
        thrust stays within the curve's, and 0. The root lies at the first candidate whose right
        limit g_hi >= 0 (a jump straddles 0 there) or by linear interpolation from the candidate
        before it; z_lo or z_hi when g keeps one sign. Found by walking the candidates from 0
        (the root is rarely more than a piece or two away), after ``_WALK`` steps by a galloping
        search over all of them.
        """
        t_lo, t_hi = self._t_range
        act = [(wi, ni) for wi, ni in zip(w, n, strict=True) if ni != 0.0]
        if not act:
            return 0.0
        z_lo, z_hi = -math.inf, math.inf
        for wi, ni in act:
            e0, e1 = (t_lo - wi) / ni, (t_hi - wi) / ni
            z_lo = max(z_lo, min(e0, e1))
            z_hi = min(z_hi, max(e0, e1))
        if z_lo > z_hi:  # a target is already beyond the curve's range: no shift helps all
            return 0.0
        z = min(max(0.0, z_lo), z_hi)
        g_lo, g_hi = self._g(z, w, n)
        up = g_hi < 0.0
        for _ in range(_WALK):
            zn = self._next_candidate(z, act, up)
            if zn is None or not z_lo <= zn <= z_hi:
                zn = z_hi if up else z_lo
                if zn == z:  # at the range's end: g keeps its sign over the whole range
                    return zn
            gn_lo, gn_hi = self._g(zn, w, n)
            if up and gn_hi >= 0.0:  # bracket [z, zn]
                return zn if gn_lo <= 0.0 else z + (0.0 - g_hi) * (zn - z) / (gn_lo - g_hi)
            if not up and gn_hi < 0.0:  # bracket [zn, z]
                return z if g_lo <= 0.0 else zn + (0.0 - gn_hi) * (z - zn) / (g_lo - gn_hi)
            z, g_lo, g_hi = zn, gn_lo, gn_hi
        return self._balance_all(w, n, act, z_lo, z_hi)

    def _next_candidate(self, z: float, act: list[tuple[float, float]], up: bool) -> float | None:
        """The nearest candidate (t - w_i) / n_i beyond z (above if ``up``), over all motors."""
        T = self._cand
        L = len(T)
        best: float | None = None
        for wi, ni in act:
            W = wi + z * ni
            if up == (ni > 0.0):  # the next thrust above W
                k = bisect_right(T, W)
                if k < L and not ((T[k] - wi) / ni > z if up else (T[k] - wi) / ni < z):
                    k += 1  # W rounded onto or past T[k]
            else:  # the next thrust below W
                k = bisect_left(T, W) - 1
                if k >= 0 and not ((T[k] - wi) / ni > z if up else (T[k] - wi) / ni < z):
                    k -= 1
            if 0 <= k < L:
                c = (T[k] - wi) / ni
                if best is None or (c < best if up else c > best):
                    best = c
        return best

    def _balance_all(self, w: list[float], n: tuple[float, ...], act: list[tuple[float, float]],
                     z_lo: float, z_hi: float) -> float:  # fmt: skip
        """``_balance`` by a galloping search from 0 over every candidate at once."""
        cands = {z_lo, z_hi, 0.0}
        for wi, ni in act:
            cands.update((t - wi) / ni for t in self._cand)
        C = sorted(c for c in cands if z_lo <= c <= z_hi)
        cache: dict[int, tuple[float, float]] = {}

        def g(j: int) -> tuple[float, float]:
            v = cache.get(j)
            if v is None:
                v = cache[j] = self._g(C[j], w, n)
            return v

        # the first index with g_hi(C[j]) >= 0 (g_hi is non-decreasing), galloping from z = 0
        start = bisect_left(C, min(max(0.0, z_lo), z_hi))
        last = len(C) - 1
        if g(start)[1] >= 0.0:
            lo, hi, step = start, start, 1  # g_hi(C[hi]) >= 0; search below
            while lo > 0:
                lo = max(0, hi - step)
                if g(lo)[1] >= 0.0:
                    hi, step = lo, 2 * step
                else:
                    break
            if g(lo)[1] >= 0.0:  # everything from C[0] up: z_lo (a hit there, or g > 0)
                return z_lo
        else:
            lo, hi, step = start, start, 1  # g_hi(C[lo]) < 0; search above
            while True:
                if lo == last:
                    return z_hi  # g < 0 over the whole range
                hi = min(last, lo + step)
                if g(hi)[1] >= 0.0:
                    break
                lo, step = hi, 2 * step
        while hi - lo > 1:  # g_hi(C[lo]) < 0 <= g_hi(C[hi])
            mid = (lo + hi) // 2
            if g(mid)[1] >= 0.0:
                hi = mid
            else:
                lo = mid
        g1 = g(hi)[0]
        if g1 <= 0.0:  # the jump at C[hi] straddles 0
            return C[hi]
        g0 = g(lo)[1]
        return C[lo] + (0.0 - g0) * (C[hi] - C[lo]) / (g1 - g0)


class _Piecewise:
    """np.interp for one x on a strictly increasing table (clamped at its ends), plain floats."""

    __slots__ = ("_fp", "_slope", "_x0", "_x1", "_xp", "_y0", "_y1")

    def __init__(self, xp: list[float], fp: list[float]) -> None:
        self._xp, self._fp = xp, fp
        self._slope = [(fp[k + 1] - fp[k]) / (xp[k + 1] - xp[k]) for k in range(len(xp) - 1)]
        self._x0, self._x1, self._y0, self._y1 = xp[0], xp[-1], fp[0], fp[-1]

    def __call__(self, x: float) -> float:
        if x <= self._x0:
            return self._y0
        if x >= self._x1:
            return self._y1
        j = bisect_right(self._xp, x) - 1
        return self._fp[j] + (x - self._xp[j]) * self._slope[j]


# --- internals --------------------------------------------------------------------------------
_HOPS = 32
_WALK = 8
"""Candidates ``PilotInverse._balance`` walks before it searches them all at once."""
_STARTS = 3
"""Grid solutions (distinct basins) the local search starts from."""
_START_MARGIN = 1.02
"""Other basins are refined when their grid cost is within 2 % (+1 N^2) of the best's."""
_STEPS = (-2, -1, 1, 2)
"""Pieces one motor may move by in one step of the local search (two crosses short pieces)."""
"""Cell moves of the local search (a handful are typical)."""
_GRID = 201
"""Grid points of motor output over [-1, 1] for the global search (4 us of PWM apart)."""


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


def _project(c: Vec, a: Vec, b: Vec, normal: Vec, lo: Vec, hi: Vec, rhs: float = 0.0) -> Vec:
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


def _cost(o: Vec, w: Vec, table: _Table) -> float:
    r = table.thrust(o) - w
    return float(r @ r)
