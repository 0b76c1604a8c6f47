"""The pilot mapping's per-wrench arithmetic compiled with numba (the bridge's hot path).

Two kernels, each the plain-float code it replaces line for line, in the same order of
operations (numba keeps IEEE semantics; fastmath is not asked for), so the numbers are those of
``PilotInverse.realizable_forces`` / ``PilotInverse.exact_inputs`` and of the mapper's forward
record, but for ``factors+ o`` and ``factors u`` (summed here in index order, by numpy's BLAS
in the interpreted code: the same to a few ulp):

- ``realize_inputs``: forces f (n,) -> each group's shift z along its missing pattern d
  (n . o(w + z n) = 0, ``PilotInverse._balance``'s walk over the curve's candidates) -> the
  outputs o_i = (PWM(sense_i f_i) - 1500) / 400 -> u = factors+ o, when that reproduces o.
  Motors asked for 0 N take the dead-band outputs of ``exact_inputs`` (its maps precomputed for
  every such set). It reports, rather than handles, the rarer cases, which the interpreted code
  keeps: a walk longer than ``WALK`` candidates, thrusts the mixer cannot make exactly.
- ``forward``: the inputs ArduSub feeds its mixer -> VECTORED_6DOF mix with its normalisation,
  PWM truncated to whole us, the T200 curve, force along e_i, wrench B f.

Why compiled: interpreted, the two are ~0.3 ms a wrench (numpy's per-call overhead and Python's
on 4- and 8-element loops), most of the mapping and of the wrench-to-MAVLink latency; compiled,
a few us. Cached on disk (``cache=True``); ``warm()`` compiles or loads them ahead of use.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

from bridge.ardusub import PWM_RANGE, YAW
from bridge.joystick import channel_offsets, manual_control_fields
from physics.t200 import PWM_NEUTRAL

__all__ = [
    "EXACT",
    "GAUSS_NEWTON",
    "LONG_WALK",
    "NOT_EXACT",
    "WALK",
    "forward",
    "manual_control_command",
    "nearest_outputs",
    "realize_inputs",
    "warm",
]

F64 = npt.NDArray[np.float64]

EXACT = 0
"""``realize_inputs``: u holds the inputs that give the shifted forces exactly."""
LONG_WALK = 1
"""A group's root lies more than ``WALK`` candidates away: nothing written, redo it all."""
NOT_EXACT = 2
"""The shifted forces are written; the mixer cannot make them exactly (a motor's range)."""
WALK = 8
"""Candidates the walk takes (``bridge.ardusub._WALK``)."""


@njit(cache=True)
def _piecewise(x: float, xp: F64, fp: F64, slope: F64) -> float:
    """``bridge.ardusub._Piecewise``: np.interp of one x, clamped at the table's ends."""
    if x <= xp[0]:
        return float(fp[0])
    if x >= xp[-1]:
        return float(fp[-1])
    j = np.searchsorted(xp, x, side="right") - 1
    return float(fp[j] + (x - xp[j]) * slope[j])


@njit(cache=True)
def _g(z: float, w: F64, n: F64, neg: tuple[F64, F64, F64], pos: tuple[F64, F64, F64],
       db_lo: float, db_hi: float) -> tuple[float, float]:  # fmt: skip
    """Left and right limits of g(z) = n . o(w + z n) (``PilotInverse._g``)."""
    g_lo = 0.0
    g_hi = 0.0
    for i in range(w.size):
        ni = n[i]
        W = w[i] + z * ni
        if W < 0.0:
            a = b = _piecewise(W, neg[0], neg[1], neg[2])
        elif W > 0.0:
            a = b = _piecewise(W, pos[0], pos[1], pos[2])
        else:
            a, b = db_lo, db_hi
        if ni > 0.0:
            g_lo += ni * a
            g_hi += ni * b
        else:
            g_lo += ni * b
            g_hi += ni * a
    return g_lo, g_hi


@njit(cache=True)
def _next_candidate(z: float, w: F64, n: F64, cand: F64, up: bool) -> tuple[bool, float]:
    """(found, the nearest candidate (t - w_i) / n_i beyond z), as
    ``PilotInverse._next_candidate``."""
    L = cand.size
    found = False
    best = 0.0
    for i in range(w.size):
        wi, ni = w[i], n[i]
        W = wi + z * ni
        if up == (ni > 0.0):
            k = np.searchsorted(cand, W, side="right")
            if k < L and not ((cand[k] - wi) / ni > z if up else (cand[k] - wi) / ni < z):
                k += 1
        else:
            k = np.searchsorted(cand, W, side="left") - 1
            if k >= 0 and not ((cand[k] - wi) / ni > z if up else (cand[k] - wi) / ni < z):
                k -= 1
        if 0 <= k < L:
            c = (cand[k] - wi) / ni
            if not found or (c < best if up else c > best):
                best = c
                found = True
    return found, best


@njit(cache=True)
def _balance(w: F64, n: F64, neg: tuple[F64, F64, F64], pos: tuple[F64, F64, F64],
             db_lo: float, db_hi: float, t_lo: float, t_hi: float,
             cand: F64) -> tuple[bool, float]:  # fmt: skip
    """(done, z) of ``PilotInverse._balance``'s walk; done False after ``WALK`` candidates."""
    if w.size == 0:
        return True, 0.0
    z_lo, z_hi = -math.inf, math.inf
    for i in range(w.size):
        e0 = (t_lo - w[i]) / n[i]
        e1 = (t_hi - w[i]) / n[i]
        z_lo = max(z_lo, min(e0, e1))
        z_hi = min(z_hi, max(e0, e1))
    if z_lo > z_hi:
        return True, 0.0
    z = min(max(0.0, z_lo), z_hi)
    g_lo, g_hi = _g(z, w, n, neg, pos, db_lo, db_hi)
    up = g_hi < 0.0
    for _ in range(WALK):
        found, zn = _next_candidate(z, w, n, cand, up)
        if not found or not z_lo <= zn <= z_hi:
            zn = z_hi if up else z_lo
            if zn == z:
                return True, zn
        gn_lo, gn_hi = _g(zn, w, n, neg, pos, db_lo, db_hi)
        if up and gn_hi >= 0.0:
            return True, (zn if gn_lo <= 0.0 else z + (0.0 - g_hi) * (zn - z) / (gn_lo - g_hi))
        if not up and gn_hi < 0.0:
            return True, (z if g_lo <= 0.0 else zn + (0.0 - gn_hi) * (z - zn) / (g_lo - gn_hi))
        z, g_lo, g_hi = zn, gn_lo, gn_hi
    return False, 0.0


@njit(cache=True)
def realize_inputs(f: F64, groups: npt.NDArray[np.int64], normal: F64, d: F64,
                   neg: tuple[F64, F64, F64], pos: tuple[F64, F64, F64],
                   pwm_neg: tuple[F64, F64, F64], pwm_pos: tuple[F64, F64, F64],
                   scalars: F64, cand: F64, sense: F64, fac: F64, fac_pinv: F64,
                   left_null: F64, idle_maps: F64, f_out: F64, u_out: F64) -> int:  # fmt: skip
    """Forces ``f`` (n,) N -> shifted forces ``f_out`` (n,) and inputs ``u_out`` (6,); the status.

    ``groups`` (G, m): the motors of each group with a missing pattern, ``normal`` and ``d``
    (G, m) its n and sense * n; ``neg``/``pos``: thrust -> output tables (x, y, slope);
    ``pwm_neg``/``pwm_pos``: force -> PWM tables; ``scalars``: dead band (lo, hi) in output
    units, the curve's thrust range (t_lo, t_hi), its force range (f_lo, f_hi); ``left_null``
    (n, q) the output patterns the inputs cannot make; ``idle_maps`` (2^n, n, q): per set of
    motors asked for 0 N (bit i: motor i), pinv(N[idle].T) in its first rows.
    """
    db_lo, db_hi, t_lo, t_hi, f_lo, f_hi = (scalars[0], scalars[1], scalars[2], scalars[3],
                                            scalars[4], scalars[5])  # fmt: skip
    n_m = f.size
    for i in range(n_m):
        f_out[i] = f[i]
    for k in range(groups.shape[0]):
        m = groups.shape[1]
        w = np.empty(m)
        for j in range(m):
            w[j] = sense[groups[k, j]] * f_out[groups[k, j]]
        done, z = _balance(w, normal[k], neg, pos, db_lo, db_hi, t_lo, t_hi, cand)
        if not done:
            return LONG_WALK
        for j in range(m):
            f_out[groups[k, j]] += z * d[k, j]
    o = np.zeros(n_m)
    key = 0
    for i in range(n_m):
        w_i = sense[i] * f_out[i]
        if not f_lo <= w_i <= f_hi:
            return NOT_EXACT
        if -1e-9 < w_i < 1e-9:
            key |= 1 << i
        elif w_i < 0.0:
            o[i] = (_piecewise(w_i, pwm_neg[0], pwm_neg[1], pwm_neg[2]) - 1500.0) / 400.0
        else:
            o[i] = (_piecewise(w_i, pwm_pos[0], pwm_pos[1], pwm_pos[2]) - 1500.0) / 400.0
    if key:
        # idle motors: the outputs nearest 1500 that keep N^T o = 0 (PilotInverse.exact_inputs)
        q = left_null.shape[1]
        r = np.zeros(q)
        for j in range(q):
            for i in range(n_m):
                if not key >> i & 1:
                    r[j] += left_null[i, j] * o[i]
        P = idle_maps[key]
        row = 0
        for i in range(n_m):
            if key >> i & 1:
                v = 0.0
                for j in range(q):
                    v += P[row, j] * -r[j]
                row += 1
                if not db_lo <= v <= db_hi:
                    return NOT_EXACT
                o[i] = v
    for a in range(6):
        s = 0.0
        for i in range(n_m):
            s += fac_pinv[a, i] * o[i]
        if abs(s) > 1.0:
            return NOT_EXACT
        u_out[a] = s
    for i in range(n_m):
        s = 0.0
        for a in range(6):
            s += fac[i, a] * u_out[a]
        if abs(s - o[i]) > 1e-9:
            return NOT_EXACT
    return EXACT


@njit(cache=True)
def forward(sent: F64, vertical: F64, horizontal: F64, sense: F64, pwm_tab: F64,
            force_tab: F64, B: F64, pwm: F64, force: F64, tau: F64) -> None:  # fmt: skip
    """ArduSub's mixer, PWM and the T200 curve forwards for the inputs ``sent`` (6, roll, pitch,
    yaw, throttle, forward, lateral): ``pwm`` (n,) whole us, ``force`` (n,) N along each e_i and
    ``tau`` (6,) = B force, written in place."""
    roll, pitch, yaw, throttle, fwd, lat = sent[0], sent[1], sent[2], sent[3], sent[4], sent[5]
    n_m = sense.size
    rpt = np.empty(n_m)
    yfl = np.empty(n_m)
    rpt_max = 0.0
    yfl_max = 0.0
    for i in range(n_m):
        rpt[i] = vertical[i, 0] * roll + vertical[i, 1] * pitch + vertical[i, 2] * throttle
        yfl[i] = horizontal[i, 0] * yaw + horizontal[i, 1] * fwd + horizontal[i, 2] * lat
        rpt_max = max(rpt_max, abs(rpt[i]))
        yfl_max = max(yfl_max, abs(yfl[i]))
    rpt_max = max(1.0, rpt_max)
    yfl_max = max(1.0, yfl_max)
    x0, x1 = pwm_tab[0], pwm_tab[-1]
    for i in range(n_m):
        p = float(math.floor(1500.0 + 400.0 * min(max(rpt[i] / rpt_max + yfl[i] / yfl_max, -1.0),
                                                  1.0)))  # fmt: skip
        pwm[i] = p
        if p <= x0:
            t = force_tab[0]
        elif p >= x1:
            t = force_tab[-1]
        else:
            k = np.searchsorted(pwm_tab, p, side="right") - 1
            t = force_tab[k] + (force_tab[k + 1] - force_tab[k]) * (p - pwm_tab[k]) / (
                pwm_tab[k + 1] - pwm_tab[k]
            )
        force[i] = sense[i] * t
    for r in range(B.shape[0]):
        s = 0.0
        for i in range(n_m):
            s += B[r, i] * force[i]
        tau[r] = s


@njit(cache=True)
def manual_control_command(u: F64, yaw_scale: float, gain: float, throttle_gain: float,
                           vertical: F64, horizontal: F64, sense: F64, pwm_tab: F64,
                           force_tab: F64, B: F64, d: F64, out: F64, pwm: F64, force: F64,
                           tau: F64) -> None:  # fmt: skip
    """The MANUAL_CONTROL transport from the pilot inputs ``u`` (6,) on, in one call: u clamped
    to [-1, 1] -> ``joystick.channel_offsets`` into ``d`` -> ``joystick.manual_control_fields``
    into ``out`` -> the inputs MANUAL mode makes of those channels, (channel - 1500) / 400 with
    yaw times ``yaw_scale`` -> ``forward`` into ``pwm``, ``force``, ``tau``. The operations of
    the mapper's step-by-step path (``PilotMapper._manual_control``, ``_Forward``) in their
    order, without a return to the interpreter between them."""
    uc = np.empty(6)
    for a in range(6):
        uc[a] = min(max(u[a], -1.0), 1.0)
    channel_offsets(uc, yaw_scale, d)
    manual_control_fields(d, gain, throttle_gain, out)
    sent = np.empty(6)
    for a in range(6):
        sent[a] = (out[4 + a] - PWM_NEUTRAL) / PWM_RANGE
    sent[YAW] *= yaw_scale
    forward(sent, vertical, horizontal, sense, pwm_tab, force_tab, B, pwm, force, tau)


def warm() -> None:
    """Compile (or load from the on-disk cache) the kernels now rather than on first use (and
    ``bridge.joystick``'s, which the pilot mapper calls beside them)."""
    channel_offsets(np.zeros(6), 1.0, np.zeros(6))
    manual_control_fields(np.zeros(6), 1.0, 1.0, np.zeros(10))
    n = 8
    tab = (np.array([-1.0, 0.0, 1.0]), np.array([-1.0, 0.0, 1.0]), np.array([1.0, 1.0]))
    realize_inputs(np.zeros(n), np.zeros((1, 4), dtype=np.int64), np.ones((1, 4)),
                   np.ones((1, 4)), tab, tab, tab, tab, np.zeros(6), np.zeros(3), np.ones(n),
                   np.zeros((n, 6)), np.zeros((6, n)), np.zeros((n, 2)), np.zeros((1 << n, n, 2)),
                   np.zeros(n), np.zeros(6))  # fmt: skip
    z = np.zeros(4)
    nearest_outputs(z, np.ones(4), z, z, np.array([-1.0, 0.0, 1.0]), np.array([-1.0, 0.0, 1.0]),
                    0.0, 0.0, 1.0, np.zeros(4))  # fmt: skip
    forward(np.zeros(6), np.zeros((n, 3)), np.zeros((n, 3)), np.ones(n),
            np.array([1100.0, 1500.0, 1900.0]), np.zeros(3), np.zeros((6, n)), np.zeros(n),
            np.zeros(n), np.zeros(6))  # fmt: skip
    manual_control_command(np.zeros(6), 1.0, 1.0, 1.0, np.zeros((n, 3)), np.zeros((n, 3)),
                           np.ones(n), np.array([1100.0, 1500.0, 1900.0]), np.zeros(3),
                           np.zeros((6, n)), np.zeros(6), np.zeros(10), np.zeros(n), np.zeros(n),
                           np.zeros(6))  # fmt: skip


@njit(cache=True)
def _phi(mu: float, c: F64, a: F64, b: F64, n: F64, o: F64) -> float:
    """n . o(mu), o(mu) the minimiser of sum c_i dist(o_i, [a_i, b_i])^2 - mu n . o on the box
    [-1, 1] (written to ``o``); at mu = 0 the interval ends nearest the plane's side."""
    s = 0.0
    for i in range(n.size):
        step = mu * n[i] / c[i]
        v = b[i] + step if step > 0.0 else a[i] + step
        o[i] = min(max(v, -1.0), 1.0)
        s += n[i] * o[i]
    return s


@njit(cache=True)
def _project(c: F64, a: F64, b: F64, n: F64, o: F64) -> None:
    """argmin sum_i c_i dist(o_i, [a_i, b_i])^2  s.t.  n . o = 0,  |o_i| <= 1  (c > 0) into ``o``.

    The multiplier mu of n . o = 0 makes o_i(mu) = clip(b_i + mu n_i / c_i) for mu n_i > 0,
    clip(a_i + mu n_i / c_i) for mu n_i < 0 and anywhere in clip([a_i, b_i]) at mu = 0; n . o(mu)
    is non-decreasing, so its root is bracketed and found by bisection (a fixed 200 halvings:
    to the last bit of mu). The box holds o = 0, so the plane always meets it.
    """
    m = n.size
    lo_c = np.empty(m)
    hi_c = np.empty(m)
    p_lo = 0.0
    p_hi = 0.0
    for i in range(m):
        ea, eb = min(max(a[i], -1.0), 1.0), min(max(b[i], -1.0), 1.0)
        lo_c[i], hi_c[i] = (ea, eb) if n[i] > 0.0 else (eb, ea)
        p_lo += n[i] * lo_c[i]
        p_hi += n[i] * hi_c[i]
    if p_lo <= 0.0 <= p_hi:  # mu = 0: slide every motor across its interval in proportion
        theta = 0.0 if p_hi == p_lo else -p_lo / (p_hi - p_lo)
        for i in range(m):
            o[i] = lo_c[i] + theta * (hi_c[i] - lo_c[i])
        return
    big = 0.0
    for i in range(m):
        if n[i] != 0.0:
            big = max(big, 4.0 * c[i] / abs(n[i]))
    lo, hi = (0.0, big) if p_hi < 0.0 else (-big, 0.0)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        if _phi(mid, c, a, b, n, o) < 0.0:
            lo = mid
        else:
            hi = mid
    _phi(hi if p_hi < 0.0 else lo, c, a, b, n, o)


@njit(cache=True)
def _thrust(x: float, o_tab: F64, t_tab: F64) -> tuple[float, float]:
    """(T200 thrust, slope) at motor output x on the table (np.interp, clamped at the ends)."""
    k = min(max(int(np.searchsorted(o_tab, x, side="right")) - 1, 0), o_tab.size - 2)
    slope = (t_tab[k + 1] - t_tab[k]) / (o_tab[k + 1] - o_tab[k])
    if x <= o_tab[0]:
        return t_tab[0], slope
    if x >= o_tab[-1]:
        return t_tab[-1], slope
    return t_tab[k] + (x - o_tab[k]) * slope, slope


GAUSS_NEWTON = 6
"""Re-linearisations of ``nearest_outputs`` after the first projection."""


@njit(cache=True)
def nearest_outputs(w: F64, n: F64, a0: F64, b0: F64, o_tab: F64, t_tab: F64, db_lo: float,
                    db_hi: float, db_slope: float, o: F64) -> None:  # fmt: skip
    """Motor outputs ``o`` (m,) with n . o = 0, |o| <= 1 near thrusts ``w`` (m,) N: Gauss-Newton
    on sum_i (T200(o_i) - w_i)^2 (``PilotInverse.nearest_inputs``).

    Step 0 linearises each motor at the outputs [a0_i, b0_i] that give w_i on their own; step k
    at the outputs of step k - 1: T(o) ~ T(o_k) + beta_i (o - o_k), so the step is
    ``_project`` with c_i = beta_i^2 and target o_k + (w_i - T(o_k)) / beta_i (a motor at 0 N
    in the dead band: the dead band; a flat piece: the curve's smallest non-zero slope). A step
    is kept only while it lowers the cost: at most 1 + ``GAUSS_NEWTON`` projections.
    """
    m = w.size
    c = np.empty(m)
    a = np.empty(m)
    b = np.empty(m)
    for i in range(m):
        a[i], b[i] = a0[i], b0[i]
        _, beta = _thrust(a0[i], o_tab, t_tab)
        c[i] = beta * beta if beta > 0.0 else db_slope * db_slope
    _project(c, a, b, n, o)
    cost = 0.0
    for i in range(m):
        t, _ = _thrust(o[i], o_tab, t_tab)
        cost += (t - w[i]) ** 2
    trial = np.empty(m)
    for _ in range(GAUSS_NEWTON):
        for i in range(m):
            t, beta = _thrust(o[i], o_tab, t_tab)
            if w[i] == 0.0 and db_lo <= o[i] <= db_hi:
                a[i], b[i], c[i] = db_lo, db_hi, db_slope * db_slope
                continue
            if beta <= 0.0:
                beta = db_slope
            a[i] = b[i] = o[i] + (w[i] - t) / beta
            c[i] = beta * beta
        _project(c, a, b, n, trial)
        new = 0.0
        for i in range(m):
            t, _ = _thrust(trial[i], o_tab, t_tab)
            new += (t - w[i]) ** 2
        if not new < cost:
            break
        cost = new
        for i in range(m):
            o[i] = trial[i]
