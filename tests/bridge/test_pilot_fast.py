"""The restructured pilot mapping (``PilotInverse``, the plain-float ``PilotMapper`` path)
against the former numpy implementation, kept below verbatim as the reference: the same forces,
inputs and messages, within 1e-9."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from bridge.ardusub import (
    FORWARD,
    HORIZONTAL,
    LATERAL,
    PITCH,
    PWM_RANGE,
    RC_CHANNEL_AXES,
    ROLL,
    THROTTLE,
    VERTICAL,
    YAW,
    Mixer,
    motor_pwm,
)
from bridge.config import BridgeConfig, PilotTransport, config_from_dict
from bridge.mappers import (
    ManualControlOut,
    PilotMapper,
    RcOverrideOut,
    _rc,
    check_actuator_messages,
    make_mapper,
)
from bridge.pilot_inverse import PilotInverse, pilot_inputs_for_thrusts, realizable_forces
from interfaces.arrays import Vec, Vec6, as_matrix, as_vector
from physics.allocation import Allocator, allocate
from physics.t200 import PWM_NEUTRAL, T200Curve, t200_curve

Arr = npt.NDArray[np.float64]

# --- the former implementation (reference) ------------------------------------------------------


def _target(t: Arr, o: Arr, db: tuple[float, float], w: Arr) -> tuple[Arr, Arr]:
    """Interval [a, b] of outputs giving thrust w (clipped to the curve's range)."""
    w = np.clip(w, t[0], t[-1])
    a = np.empty_like(w)
    zero = np.flatnonzero(t == 0.0)
    neg_t, neg_o = t[: zero[0] + 1], o[: zero[0] + 1]
    pos_t, pos_o = t[zero[-1] :], o[zero[-1] :]
    a[w < 0] = np.interp(w[w < 0], neg_t, neg_o)
    a[w > 0] = np.interp(w[w > 0], pos_t, pos_o)
    a[w == 0] = db[0]
    b = a.copy()
    b[w == 0] = db[1]
    return a, b


def balance(w: Arr, n: Arr, curve: T200Curve) -> float:
    """z with n . o(w + z n) = 0 (the former ``bridge.ardusub._balance``)."""
    o_tab = (curve.pwm - PWM_NEUTRAL) / PWM_RANGE
    t_tab = curve.force
    db = tuple((e - PWM_NEUTRAL) / PWM_RANGE for e in curve.deadband)
    t_lo, t_hi = float(t_tab[0]), float(t_tab[-1])
    act = n != 0.0
    ends = np.stack([(t_lo - w[act]) / n[act], (t_hi - w[act]) / n[act]])
    z_lo, z_hi = float(ends.min(axis=0).max()), float(ends.max(axis=0).min())
    if z_lo > z_hi:
        return 0.0
    z = (t_tab[None, :] - w[act, None]) / n[act, None]
    z = np.unique(np.concatenate([[z_lo, z_hi, 0.0], z.ravel()]))
    z = z[(z >= z_lo) & (z <= z_hi)]
    W = w[None, :] + z[:, None] * n[None, :]
    a, b = _target(t_tab, o_tab, db, W.ravel())  # type: ignore[arg-type]
    na, nb = (a.reshape(W.shape) * n), (b.reshape(W.shape) * n)
    g_lo = np.minimum(na, nb).sum(axis=1)
    g_hi = np.maximum(na, nb).sum(axis=1)
    hit = np.flatnonzero((g_lo <= 0.0) & (g_hi >= 0.0))
    if hit.size:
        return float(z[hit[0]])
    if g_lo[0] > 0.0:
        return z_lo
    if g_hi[-1] < 0.0:
        return z_hi
    k = int(np.flatnonzero(g_hi < 0.0)[-1])
    g0, g1 = g_hi[k], g_lo[k + 1]
    return float(z[k] + (0.0 - g0) * (z[k + 1] - z[k]) / (g1 - g0))


def reference_realizable_forces(
    f: npt.ArrayLike, curve: T200Curve, B: npt.ArrayLike, mixer: Mixer
) -> Vec:
    """The former ``bridge.ardusub.realizable_forces``."""
    n = mixer.n_motors
    fv = as_vector(f, n, "f")
    Bm = as_matrix(B, (6, n), "B")
    out = fv.copy()
    for grp in mixer._groups:
        if grp.normal is None:
            continue
        d = np.zeros(n)
        d[grp.motors] = mixer.sense[grp.motors] * grp.normal
        assert float(np.linalg.norm(Bm @ d)) <= 1e-9 * max(1.0, float(np.abs(Bm).max()))
        w = mixer.sense[grp.motors] * fv[grp.motors]
        out[grp.motors] = fv[grp.motors] + balance(w, grp.normal, curve) * d[grp.motors]
    return out


def _mix(u: Vec6, m: Mixer) -> Vec:
    rpt = m.factors[:, list(VERTICAL)] @ u[list(VERTICAL)]
    yfl = m.factors[:, list(HORIZONTAL)] @ u[list(HORIZONTAL)]
    rpt_max = max(1.0, float(np.abs(rpt).max()))
    yfl_max = max(1.0, float(np.abs(yfl).max()))
    return np.clip(rpt / rpt_max + yfl / yfl_max, -1.0, 1.0)


def _joystick_channel(v: Vec, scale: float, base: float) -> Vec:
    return np.clip(np.trunc(v * scale + base), 1100.0, 1900.0)


def _reach(target: Vec, scale: float, base: float, lo: float, hi: float) -> Vec:
    v = np.clip(np.ceil((target - base) / scale - 1e-9), lo, hi)
    short = (_joystick_channel(v, scale, base) < target) & (v < hi)
    return np.where(short, v + 1.0, v)


_MC_AXES = [FORWARD, LATERAL, YAW]
_RC_AXES = list(RC_CHANNEL_AXES)


class ReferencePilot:
    """The former ``bridge.service.PilotMapper`` pipeline: tau -> (messages, pwm, force, u)."""

    def __init__(self, B: Arr, curve: T200Curve, alloc: Allocator, *, transport: str,
                 gain: float) -> None:  # fmt: skip
        self.B, self.curve, self.alloc, self.gain = B, curve, alloc, gain
        self.mixer = Mixer.vectored_6dof(B)
        self.factors_pinv = np.linalg.pinv(self.mixer.factors)
        U, _, _ = np.linalg.svd(self.mixer.factors)
        self.left_null = U[:, 6:]
        db = curve.deadband
        self.dead_band = ((db[0] - PWM_NEUTRAL) / PWM_RANGE, (db[1] - PWM_NEUTRAL) / PWM_RANGE)
        self.encode: Callable[[Vec6], tuple[tuple[object, ...], Vec6]] = (
            self._manual_control if transport == "manual_control" else self._rc_override
        )

    def inputs(self, tau: Vec6) -> tuple[Vec, Vec6]:
        """(realizable forces, pilot inputs) for tau."""
        res = allocate(tau, self.alloc)
        f = reference_realizable_forces(res.forces, self.curve, self.B, self.mixer)
        u = self.reachable_inputs(f)
        if u is None:
            u = pilot_inputs_for_thrusts(f, self.curve, mixer=self.mixer).inputs
        return f, u

    def command(self, tau: Vec6) -> tuple[tuple[object, ...], Vec, Vec, Vec6]:
        """(messages, pwm, force, tau_achieved)."""
        _, u = self.inputs(np.asarray(tau, dtype=np.float64))
        msgs, sent = self.encode(np.clip(u, -1.0, 1.0))
        check_actuator_messages(msgs)  # type: ignore[arg-type]
        pwm = motor_pwm(_mix(np.clip(sent, -1.0, 1.0), self.mixer), quantize=True)
        force = self.mixer.sense * self.curve.pwm_to_force(pwm)
        return msgs, pwm, force, self.B @ force

    def reachable_inputs(self, f: Vec) -> Vec6 | None:
        w = self.mixer.sense * f
        if not ((w >= self.curve.f_min) & (w <= self.curve.f_max)).all():
            return None
        idle = np.abs(w) < 1e-9
        o = (self.curve.force_to_pwm(np.where(idle, 0.0, w)) - PWM_NEUTRAL) / PWM_RANGE
        if idle.any():
            N = self.left_null
            o[idle] = np.linalg.lstsq(N[idle].T, -N[~idle].T @ o[~idle], rcond=None)[0]
            lo, hi = self.dead_band
            if not ((o[idle] >= lo) & (o[idle] <= hi)).all():
                return None
        u: Vec6 = self.factors_pinv @ o
        if np.abs(u).max() > 1.0 or np.abs(self.mixer.factors @ u - o).max() > 1e-9:
            return None
        return u

    def _manual_control(self, u: Vec6) -> tuple[tuple[object, ...], Vec6]:
        g = self.gain
        d = np.clip(np.rint(PWM_RANGE * u), -PWM_RANGE, PWM_RANGE)
        s = 0.4 * g
        xyr = _reach(d[_MC_AXES] + PWM_NEUTRAL, s, PWM_NEUTRAL, -1000.0, 1000.0)
        base = float(int(PWM_NEUTRAL - 400.0 * g))
        z = _reach(np.array([d[THROTTLE] + PWM_NEUTRAL]), 0.8 * g, base, 0.0, 1000.0)
        ch = np.empty(6)
        ch[_MC_AXES] = _joystick_channel(xyr, s, PWM_NEUTRAL)
        ch[THROTTLE] = _joystick_channel(z, 0.8 * g, base)[0]
        ch[[PITCH, ROLL]] = d[[PITCH, ROLL]] + PWM_NEUTRAL
        sent = (ch - PWM_NEUTRAL) / PWM_RANGE
        x, y, r = (int(v) for v in xyr.tolist())
        pitch, roll = (int(v) for v in ch[[PITCH, ROLL]].tolist())
        return (ManualControlOut(x=x, y=y, z=int(z[0]), r=r), _rc({1: pitch, 2: roll})), sent

    def _rc_override(self, u: Vec6) -> tuple[tuple[object, ...], Vec6]:
        d = np.clip(np.rint(PWM_RANGE * u[_RC_AXES]), -PWM_RANGE, PWM_RANGE)
        sent = np.empty(6)
        sent[_RC_AXES] = d / PWM_RANGE
        channels = {c: int(PWM_NEUTRAL + v) for c, v in enumerate(d.tolist(), start=1)}
        return (_rc(channels),), sent


# --- the tests ----------------------------------------------------------------------------------

SIGMA = np.array([15.0, 15.0, 15.0, 0.8, 0.8, 0.8])
"""Typical DP wrench spread, N and N m (as bench/bench_bridge.py)."""


def _wrenches(seed: int, count: int) -> list[npt.NDArray[np.float64]]:
    """Typical, small, large (saturating) and sparse wrenches, and a few exact special ones."""
    rng = np.random.default_rng(seed)
    out = [np.zeros(6), np.array([0.0, 0, 0, 0, 1.32, 0]), np.array([20.0, 0, 0, 0, 0, 0]),
           np.array([0.0, 0, -80.0, 0, 0, 5.0]), np.array([300.0, 0, 0, 0, 0, 0])]  # fmt: skip
    for k in range(count):
        t = rng.normal(size=6) * SIGMA * (0.01, 0.3, 1.0, 1.0, 3.0, 6.0, 20.0)[k % 7]
        if k % 5 == 0:
            t[rng.choice(6, size=int(rng.integers(1, 6)), replace=False)] = 0.0
        out.append(t)
    return out


@pytest.fixture(scope="module")
def cfg() -> BridgeConfig:
    return config_from_dict({})


@pytest.mark.parametrize("voltage", [12.0, 14.8, 16.0])
def test_realizable_forces_match_the_former_implementation(voltage: float,
                                                           cfg: BridgeConfig) -> None:  # fmt: skip
    B = cfg.vehicle.B_config
    curve = t200_curve(voltage)
    mixer = Mixer.vectored_6dof(B)
    lo, hi = mixer.force_limits(curve)
    alloc = Allocator.from_vehicle(cfg.vehicle, f_min=lo, f_max=hi)
    inv = PilotInverse(curve, B, mixer=mixer)
    rng = np.random.default_rng(11)
    forces = [allocate(t, alloc).forces for t in _wrenches(1, 700)]
    forces += [rng.uniform(-60.0, 60.0, 8) for _ in range(150)]  # beyond the motors' range too
    forces += [np.where(rng.random(8) < 0.5, 0.0, rng.normal(0, 5.0, 8)) for _ in range(150)]
    worst = 0.0
    for f in forces:
        f0 = f.copy()
        ref = reference_realizable_forces(f, curve, B, mixer)
        got = inv.realizable_forces(f)
        worst = max(worst, float(np.abs(got - ref).max()))
        np.testing.assert_array_equal(f, f0)  # nothing mutated
    assert worst <= 1e-9
    assert not inv.realizable_forces(forces[7]).flags.writeable
    np.testing.assert_array_equal(realizable_forces(forces[7], curve, B, mixer=mixer),
                                  inv.realizable_forces(forces[7]))  # fmt: skip


def test_the_walk_and_the_full_search_find_the_same_shift(cfg: BridgeConfig) -> None:
    """``_balance`` walks a few candidates, then searches them all: both give one root."""
    inv = PilotInverse(t200_curve(16.0), cfg.vehicle.B_config)
    rng = np.random.default_rng(5)
    t_lo, t_hi = inv._t_range
    n = (0.5, -0.5, -0.5, 0.5)
    long_walks = 0
    for _ in range(400):
        w = rng.uniform(t_lo, t_hi, 4).tolist()
        act = list(zip(w, n, strict=True))
        e = [((t_lo - wi) / ni, (t_hi - wi) / ni) for wi, ni in act]
        z_lo, z_hi = max(min(a) for a in e), min(max(a) for a in e)
        if z_lo > z_hi:
            continue
        z = inv._balance(w, n)
        assert z == pytest.approx(inv._balance_all(w, n, act, z_lo, z_hi), rel=0, abs=1e-9)
        long_walks += abs(z) > 10.0
    assert long_walks > 20  # the full search was exercised, not only the walk


@pytest.mark.parametrize(("transport", "gain"), [(PilotTransport.MANUAL_CONTROL, 1.0),
                                                 (PilotTransport.MANUAL_CONTROL, 0.5),
                                                 (PilotTransport.RC_OVERRIDE, 1.0)])  # fmt: skip
def test_pilot_commands_match_the_former_pipeline(transport: PilotTransport, gain: float,
                                                  cfg: BridgeConfig) -> None:  # fmt: skip
    pilot = dataclasses.replace(cfg.output.pilot, transport=transport, joystick_gain=gain)
    m = make_mapper(cfg.vehicle, dataclasses.replace(cfg.output, pilot=pilot))
    assert isinstance(m, PilotMapper)
    ref = ReferencePilot(cfg.vehicle.B_config, t200_curve(16.0), m.allocator,
                         transport=transport.value, gain=gain)  # fmt: skip
    exact = 0
    misses: list[tuple[float, float]] = []
    for tau in _wrenches(2, 200):
        t0 = tau.copy()
        cmd = m.command(tau)
        msgs, pwm, force, tau_achieved = ref.command(tau)
        np.testing.assert_array_equal(tau, t0)
        f, _ = ref.inputs(tau)
        res = allocate(tau, m.allocator)
        u = m.reachable_inputs(m.inverse.realizable_forces(res.forces))
        u_old = ref.reachable_inputs(f)
        assert (u is None) == (u_old is None)
        if u is None or u_old is None:
            # not exactly reachable: the bounded least squares (``nearest_inputs``) against
            # the former global search, on how far each lands from the allocated wrench
            misses.append(
                (
                    float(np.linalg.norm(cmd.tau_achieved - res.tau_achieved)),
                    float(np.linalg.norm(tau_achieved - res.tau_achieved)),
                )
            )
            continue
        assert _fields(cmd.messages) == _fields(msgs)
        np.testing.assert_array_equal(cmd.pwm, pwm)
        np.testing.assert_allclose(cmd.force, force, rtol=0, atol=1e-9)
        np.testing.assert_allclose(cmd.tau_achieved, tau_achieved, rtol=0, atol=1e-9)
        np.testing.assert_allclose(u, u_old, rtol=0, atol=1e-9)
        exact += 1
    assert exact >= 110  # most went the exact way (the large ones saturate)
    new, old = np.array(misses).T
    assert len(misses) >= 30
    assert new.mean() <= 1.1 * old.mean() + 0.5  # N and N m: about as close as the search


def _fields(messages: Any) -> list[tuple[int, ...]]:
    out: list[tuple[int, ...]] = []
    for msg in messages:
        if isinstance(msg, ManualControlOut):
            out.append((msg.x, msg.y, msg.z, msg.r))
        else:
            assert isinstance(msg, RcOverrideOut)
            out.append(tuple(msg.channels))
    for values in out:
        assert all(type(v) is int for v in values)
    return out


def test_the_inverse_refuses_a_geometry_its_shift_would_disturb_at_construction(
    cfg: BridgeConfig,
) -> None:
    B = np.array(cfg.vehicle.B_config)
    B[:, 4] *= 1.2  # vertical thruster 5 no longer cancels the others
    with pytest.raises(ValueError, match=r"motors \[5, 6, 7, 8\] .* would change the wrench"):
        PilotInverse(t200_curve(16.0), B)
    with pytest.raises(ValueError, match=r"B: expected shape \(6, 8\)"):
        PilotInverse(t200_curve(16.0), B[:, :7])
    inv = PilotInverse(t200_curve(16.0), cfg.vehicle.B_config)
    with pytest.raises(ValueError, match=r"f: expected finite numbers"):
        inv.realizable_forces([0.0, 0, 0, 0, 0, 0, 0, np.nan])
    with pytest.raises(ValueError, match=r"f: expected shape \(8,\)"):
        inv.exact_inputs(np.zeros(6))
