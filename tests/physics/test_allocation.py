"""physics.allocation: exact when feasible, never outside the limits, the documented priority."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog, lsq_linear, minimize

from interfaces.errors import ConfigError
from physics.allocation import DEFAULT_PRIORITY, Allocator, allocate
from physics.effectiveness import effectiveness_from_vehicle
from physics.t200 import KGF
from physics.vehicle import VehicleParams

SETTINGS = settings(max_examples=60, deadline=None)
F_MAX = 5.245 * KGF  # 51.436 N, T200 forward at 16 V
F_REV = 4.069 * KGF  # 39.903 N, T200 reverse at 16 V
SURGE_MAX = 2.0 * (F_MAX + F_REV) / math.sqrt(2.0)  # 129.17 N: four horizontal T200 at 45 deg

wrench = st.tuples(*(st.floats(-s, s, allow_nan=False) for s in (300, 300, 400, 80, 50, 80)))


def limits(alloc: Allocator) -> list[tuple[float, float]]:
    return list(zip(alloc.f_min.tolist(), alloc.f_max.tolist(), strict=True))


def feasible(tau: npt.ArrayLike, alloc: Allocator) -> bool:
    """Is there f within the limits with B f = tau (LP, HiGHS)?"""
    res = linprog(
        np.zeros(alloc.n_thrusters),
        A_eq=alloc.B,
        b_eq=np.asarray(tau, float),
        bounds=limits(alloc),
        method="highs",
    )
    return bool(res.status == 0)


def min_norm_oracle(tau: npt.ArrayLike, alloc: Allocator) -> npt.NDArray[np.float64]:
    """min ||f|| s.t. B f = tau within the limits, by SLSQP (a feasible tau)."""
    t = np.asarray(tau, float)
    x0 = np.clip(alloc.B_pinv @ t, alloc.f_min, alloc.f_max)
    res = minimize(lambda f: f @ f, x0, jac=lambda f: 2 * f,
                   method="SLSQP", bounds=list(zip(alloc.f_min, alloc.f_max, strict=True)),
                   constraints=[{"type": "eq", "fun": lambda f: alloc.B @ f - t,
                                 "jac": lambda f: alloc.B}],
                   options={"ftol": 1e-15, "maxiter": 500})  # fmt: skip
    # Status 8 ("positive directional derivative") is SLSQP stopping at rounding level.
    assert res.status in (0, 8), res.message
    assert np.abs(alloc.B @ res.x - t).max() < 1e-7
    return np.asarray(res.x)


def level_costs(f: npt.ArrayLike, tau: npt.ArrayLike, alloc: Allocator) -> list[float]:
    """||W_k (B_k f - tau_k)||^2 per priority level."""
    e = alloc.B @ np.asarray(f, float) - np.asarray(tau, float)
    return [float(np.sum((alloc.weights[list(lv)] * e[list(lv)]) ** 2)) for lv in alloc.priority]


def steepest_descent(tau: npt.ArrayLike, alloc: Allocator, f: npt.ArrayLike, k: int) -> float:
    """Most negative rate of change of level k's cost along a feasible direction d at f (LP).

    d keeps every earlier level's wrench (B_<k d = 0), respects the active limits (d_i >= 0 at
    f_min, <= 0 at f_max, within 1e-9 N) and |d_i| <= 1. Level k's cost is convex, so f is
    optimal for it given the earlier levels iff this is >= 0: a test without the slack a
    numerical optimiser has.
    """
    t = np.asarray(tau, float)
    f = np.asarray(f, float)
    rows = list(alloc.priority[k])
    earlier = [a for lv in alloc.priority[:k] for a in lv]
    A = alloc.weights[rows, None] * alloc.B[rows]
    grad = 2.0 * A.T @ (A @ f - alloc.weights[rows] * t[rows])
    lo = np.where(f <= alloc.f_min + 1e-9, 0.0, -1.0)  # a limit within 1e-9 N is active
    hi = np.where(f >= alloc.f_max - 1e-9, 0.0, 1.0)
    res = linprog(grad, A_eq=alloc.B[earlier] if earlier else None,
                  b_eq=np.zeros(len(earlier)) if earlier else None,
                  bounds=list(zip(lo, hi, strict=True)), method="highs")  # fmt: skip
    assert res.status == 0
    return float(res.fun)


# --- the fast path and feasible requests ------------------------------------------------------


def test_small_wrench_takes_the_pseudo_inverse_exactly(alloc: Allocator) -> None:
    tau = np.array([10.0, 5.0, -20.0, 1.0, 2.0, 3.0])
    r = allocate(tau, alloc)
    assert not r.constrained
    np.testing.assert_allclose(r.forces, alloc.B_pinv @ tau, rtol=0, atol=1e-12)
    np.testing.assert_allclose(alloc.B @ r.forces, tau, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.tau_error, np.zeros(6), rtol=0, atol=1e-12)
    assert not r.saturated.any()


def test_zero_wrench_gives_zero_forces(alloc: Allocator) -> None:
    r = allocate(np.zeros(6), alloc)
    np.testing.assert_array_equal(r.forces, np.zeros(8))
    assert not r.constrained


def test_surge_129_n_is_the_feasible_edge(alloc: Allocator, heavy: VehicleParams) -> None:
    assert heavy.tau_max[0] == pytest.approx(SURGE_MAX, rel=1e-9)
    r = allocate([129.0, 0, 0, 0, 0, 0], alloc)
    assert r.constrained  # B+ asks 45.6 N of each horizontal thruster: beyond the 39.9 N reverse
    np.testing.assert_allclose(r.tau_achieved, [129.0, 0, 0, 0, 0, 0], rtol=0, atol=1e-9)
    # Rear thrusters (3, 4) push backwards along e at their 39.9 N limit, front ones give the rest.
    np.testing.assert_allclose(r.forces[2:4], [-F_REV, -F_REV], rtol=1e-12)
    np.testing.assert_allclose(r.forces[:2], [129.0 * math.sqrt(2) / 2 - F_REV] * 2, rtol=1e-9)
    np.testing.assert_array_equal(r.saturated, [False, False, True, True] + [False] * 4)
    # Pitch from the horizontal thrusters 8.5 cm below the CO, cancelled by the vertical ones.
    np.testing.assert_allclose(r.forces[4:], np.array([-1, -1, 1, 1]) * 0.085 * 129.0 / 0.48,
                               rtol=1e-9)  # fmt: skip


def test_surge_beyond_the_edge_gives_the_edge_and_reports_the_rest(alloc: Allocator) -> None:
    r = allocate([130.0, 0, 0, 0, 0, 0], alloc)
    np.testing.assert_allclose(r.tau_achieved, [SURGE_MAX, 0, 0, 0, 0, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.tau_error, [130.0 - SURGE_MAX, 0, 0, 0, 0, 0], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(r.saturated[:4], [True] * 4)
    assert not r.saturated[4:].any()
    r_back = allocate([-130.0, 0, 0, 0, 0, 0], alloc)
    np.testing.assert_allclose(r_back.tau_achieved[0], -SURGE_MAX, rtol=1e-12)


def test_feasible_but_constrained_request_is_exact_and_minimum_norm(alloc: Allocator) -> None:
    tau = np.array([100.0, -20.0, 60.0, 3.0, -2.0, 4.0])
    assert feasible(tau, alloc)
    r = allocate(tau, alloc)
    assert r.constrained
    np.testing.assert_allclose(r.tau_achieved, tau, rtol=0, atol=1e-9)
    oracle = min_norm_oracle(tau, alloc)
    assert np.linalg.norm(r.forces) == pytest.approx(np.linalg.norm(oracle), rel=1e-7)
    np.testing.assert_allclose(r.forces, oracle, rtol=0, atol=1e-5)


@SETTINGS
@given(st.lists(st.floats(0.0, 1.0), min_size=8, max_size=8))
def test_every_wrench_the_thrusters_can_make_is_met_exactly(
    alloc: Allocator, s: list[float]
) -> None:
    f = alloc.f_min + np.array(s) * (alloc.f_max - alloc.f_min)
    tau = alloc.B @ f
    r = allocate(tau, alloc)
    np.testing.assert_allclose(r.tau_achieved, tau, rtol=0, atol=1e-8)
    assert (r.forces >= alloc.f_min).all()
    assert (r.forces <= alloc.f_max).all()
    assert np.linalg.norm(r.forces) <= np.linalg.norm(f) + 1e-9  # minimum norm


# --- limits, flags, priority ------------------------------------------------------------------


@SETTINGS
@given(wrench)
def test_forces_never_leave_their_limits(alloc: Allocator, t: tuple[float, ...]) -> None:
    tau = np.array(t)
    r = allocate(tau, alloc)
    assert (r.forces >= alloc.f_min).all()
    assert (r.forces <= alloc.f_max).all()
    np.testing.assert_array_equal(r.tau_achieved, alloc.B @ r.forces)
    np.testing.assert_array_equal(r.tau_error, tau - r.tau_achieved)
    at_limit = np.isclose(r.forces, alloc.f_min, rtol=0, atol=1e-7) | np.isclose(
        r.forces, alloc.f_max, rtol=0, atol=1e-7)  # fmt: skip
    np.testing.assert_array_equal(r.saturated, at_limit)
    if feasible(tau, alloc):
        np.testing.assert_allclose(r.tau_error, np.zeros(6), rtol=0, atol=1e-8)
    else:
        assert r.constrained
        assert r.saturated.any()
        assert np.abs(r.tau_error).max() > 1e-9


@settings(max_examples=25, deadline=None)
@given(wrench)
def test_each_level_is_the_best_given_the_earlier_ones(
    alloc: Allocator, t: tuple[float, ...]
) -> None:
    tau = np.array(t) * 2.0  # mostly infeasible
    f = allocate(tau, alloc).forces
    for k in range(len(alloc.priority)):
        rate = steepest_descent(tau, alloc, f, k)
        assert rate >= -1e-7, f"level {k} could still improve at rate {rate}"
    # Level 0 against an independent bounded least squares (BVLS).
    rows = list(alloc.priority[0])
    best = lsq_linear(alloc.B[rows], tau[rows], bounds=(alloc.f_min, alloc.f_max),
                      method="bvls", tol=1e-14)  # fmt: skip
    assert level_costs(f, tau, alloc)[0] == pytest.approx(2 * best.cost, rel=1e-8, abs=1e-12)


def test_huge_surge_with_modest_yaw_keeps_the_yaw_exact(alloc: Allocator) -> None:
    tau = np.array([500.0, 0.0, 0.0, 0.0, 0.0, 2.0])
    r = allocate(tau, alloc)
    np.testing.assert_allclose(r.tau_error[1:], np.zeros(5), rtol=0, atol=1e-9)
    # Surge is the most the thrusters give with N = 2 and the rest 0 (an LP): 121.68 N.
    res = linprog(-alloc.B[0], A_eq=alloc.B[1:], b_eq=tau[1:], bounds=limits(alloc), method="highs")
    assert r.tau_achieved[0] == pytest.approx(-res.fun, rel=1e-9)
    assert r.tau_achieved[0] == pytest.approx(121.682, abs=1e-3)


def test_attitude_beats_depth_and_depth_beats_surge(alloc: Allocator) -> None:
    # 300 N up with 15 N m pitch: more than the vertical thrusters give; the pitch is kept and
    # the heave is the most there is with that pitch (an LP). Strict priority lets depth use the
    # lower level's axes: the horizontal thrusters, 8.5 cm below the CO, surge at full thrust so
    # their pitch moment frees the vertical ones for heave.
    tau = np.array([0.0, 0.0, -300.0, 0.0, 15.0, 0.0])
    r = allocate(tau, alloc)
    np.testing.assert_allclose(r.tau_error[3:], np.zeros(3), rtol=0, atol=1e-9)
    lp = linprog(alloc.B[2], A_eq=alloc.B[3:], b_eq=tau[3:], bounds=limits(alloc), method="highs")
    assert r.tau_achieved[2] == pytest.approx(lp.fun, rel=1e-9)
    assert r.tau_achieved[2] == pytest.approx(-172.24, abs=0.01)
    assert r.tau_achieved[0] == pytest.approx(SURGE_MAX, rel=1e-9)
    assert r.tau_achieved[1] == pytest.approx(0.0, abs=1e-9)
    # 200 N surge with 150 N down: heave exact, and surge only what the nearly saturated
    # vertical thrusters leave room for (they must cancel the surge's pitch moment): 13.57 N.
    tau = np.array([200.0, 0.0, 150.0, 0.0, 0.0, 0.0])
    r = allocate(tau, alloc)
    np.testing.assert_allclose(r.tau_error[1:], np.zeros(5), rtol=0, atol=1e-9)
    lp = linprog(-alloc.B[0], A_eq=alloc.B[1:], b_eq=tau[1:], bounds=limits(alloc), method="highs")
    assert r.tau_achieved[0] == pytest.approx(-lp.fun, rel=1e-9)
    assert r.tau_achieved[0] == pytest.approx(13.571, abs=1e-3)


def test_torques_that_cannot_all_be_met_share_the_shortfall_by_weight(alloc: Allocator) -> None:
    tau = np.array([0.0, 0.0, 0.0, 30.0, 30.0, 30.0])
    r = allocate(tau, alloc)
    lv1 = [3, 4, 5]
    A = alloc.B[lv1]
    best = lsq_linear(A, tau[lv1], bounds=(alloc.f_min, alloc.f_max), method="bvls", tol=1e-14)
    assert float(np.sum(r.tau_error[lv1] ** 2)) == pytest.approx(2 * best.cost, rel=1e-8)
    # Weighting yaw 10x shifts the shortfall to roll and pitch.
    w = Allocator(B=alloc.B, f_min=alloc.f_min, f_max=alloc.f_max,
                  weights=np.array([1.0, 1, 1, 1, 1, 10]))  # fmt: skip
    rw = allocate(tau, w)
    assert abs(rw.tau_error[5]) < 0.2 * abs(r.tau_error[5])
    assert np.abs(rw.tau_error[3:5]).sum() > np.abs(r.tau_error[3:5]).sum()


def test_single_level_priority_is_plain_weighted_least_squares(alloc: Allocator) -> None:
    flat = Allocator(B=alloc.B, f_min=alloc.f_min, f_max=alloc.f_max,
                     priority=((0, 1, 2, 3, 4, 5),))  # fmt: skip
    tau = np.array([500.0, 0.0, 0.0, 0.0, 0.0, 2.0])
    r = allocate(tau, flat)
    best = lsq_linear(alloc.B, tau, bounds=(alloc.f_min, alloc.f_max), method="bvls", tol=1e-14)
    assert float(r.tau_error @ r.tau_error) == pytest.approx(2 * best.cost, rel=1e-8)
    assert abs(r.tau_error[5]) > 1e-3  # yaw now gives way to surge


# --- purity and validation --------------------------------------------------------------------


def test_allocate_mutates_nothing(alloc: Allocator) -> None:
    tau = np.array([300.0, -100.0, 50.0, 10.0, -5.0, 20.0])
    tau_copy = tau.copy()
    before = [a.copy() for a in (alloc.B, alloc.B_pinv, alloc.f_min, alloc.f_max, alloc.weights)]
    r1 = allocate(tau, alloc)
    r2 = allocate(tau, alloc)
    np.testing.assert_array_equal(tau, tau_copy)
    for a, b in zip((alloc.B, alloc.B_pinv, alloc.f_min, alloc.f_max, alloc.weights), before,
                    strict=True):  # fmt: skip
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(r1.forces, r2.forces)
    with pytest.raises(ValueError, match="read-only"):
        r1.forces[0] = 0.0


def test_from_vehicle_uses_the_thrusters_limits(heavy: VehicleParams, alloc: Allocator) -> None:
    np.testing.assert_allclose(alloc.f_min, [-F_REV] * 8, rtol=1e-12)
    np.testing.assert_allclose(alloc.f_max, [F_MAX] * 8, rtol=1e-12)
    assert alloc.priority == DEFAULT_PRIORITY
    np.testing.assert_array_equal(alloc.B, heavy.B_config)
    eff = effectiveness_from_vehicle(heavy)
    same = Allocator.from_effectiveness(eff, alloc.f_min, alloc.f_max)
    tau = np.array([150.0, 20.0, -30.0, 3.0, 2.0, 1.0])
    np.testing.assert_array_equal(allocate(tau, same).forces, allocate(tau, alloc).forces)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"f_min": np.full(8, 60.0)}, ConfigError, "expected f_min < f_max"),
        ({"f_min": np.zeros(7)}, ValueError, r"f_min: expected shape \(8,\)"),
        ({"weights": [1, 1, 1, 1, 1, -1]}, ConfigError, "weights: expected six values > 0"),
        ({"priority": ((0, 1, 2), (3, 4))}, ConfigError, "priority: expected non-empty groups"),
        ({"priority": ((0, 1, 2, 3, 4, 5), (5,))}, ConfigError, "each axis 0..5 exactly once"),
    ],
)
def test_bad_allocator_settings_are_rejected(
    alloc: Allocator, kwargs: dict[str, object], error: type[Exception], match: str
) -> None:
    base: dict[str, object] = {"B": alloc.B, "f_min": alloc.f_min, "f_max": alloc.f_max}
    base.update(kwargs)
    with pytest.raises(error, match=match):
        Allocator(**base)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("tau", "match"),
    [(np.zeros(5), r"tau: expected shape \(6,\), got \(5,\)"),
     ([0, 0, np.nan, 0, 0, 0], "tau: expected finite")],
)  # fmt: skip
def test_bad_wrench_is_rejected(alloc: Allocator, tau: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        allocate(tau, alloc)  # type: ignore[arg-type]


def test_vehicle_without_thrusters_is_rejected(heavy: VehicleParams) -> None:
    with pytest.raises(ConfigError, match="expected a thruster layout"):
        Allocator.from_vehicle(dataclasses.replace(heavy, thrusters=()))
