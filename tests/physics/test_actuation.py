"""physics.actuation: per-axis clip by default; thrusters allocated, clipped and lagged."""

from __future__ import annotations

import math

import numpy as np
import pytest

from interfaces.errors import ConfigError
from physics.actuation import ActuationSpec, Actuator, actuation_from_dict
from physics.allocation import Allocator, allocate
from physics.vehicle import load_vehicle

T = 0.01  # s, the control period


@pytest.fixture(scope="module")
def vehicle():  # type: ignore[no-untyped-def]
    return load_vehicle("bluerov2_heavy")


def test_the_default_clips_each_axis_to_the_vehicle_limits(vehicle) -> None:  # type: ignore[no-untyped-def]
    act = Actuator(ActuationSpec(), vehicle, T)
    tau = np.array([1e4, -1e4, 1.0, 0.5, -1e4, 0.0])
    tau0 = tau.copy()
    out, cut = act.apply(tau)
    assert np.array_equal(out, np.clip(tau0, vehicle.tau_min, vehicle.tau_max)) and cut
    assert np.array_equal(tau, tau0)
    out, cut = act.apply(np.ones(6))
    assert np.array_equal(out, np.ones(6)) and not cut


def test_thrusters_without_lag_give_a_feasible_wrench_exactly(vehicle) -> None:  # type: ignore[no-untyped-def]
    act = Actuator(ActuationSpec("thrusters"), vehicle, T)
    tau = np.array([10.0, -5.0, 8.0, 0.3, -0.4, 0.2])
    out, cut = act.apply(tau)
    np.testing.assert_allclose(out, tau, rtol=0, atol=1e-9)
    assert not cut
    f = act.forces
    assert np.all(f >= [t.f_min for t in vehicle.thrusters])
    assert np.all(f <= [t.f_max for t in vehicle.thrusters])


def test_thrusters_beyond_their_range_give_the_most_surge_they_can(vehicle) -> None:  # type: ignore[no-untyped-def]
    act = Actuator(ActuationSpec("thrusters"), vehicle, T)
    out, cut = act.apply(np.array([1e4, 0.0, 0.0, 0.0, 0.0, 0.0]))
    assert cut
    # surge has the lowest priority and the others are zero: the largest pure surge
    np.testing.assert_allclose(out, [vehicle.tau_max[0], 0, 0, 0, 0, 0], rtol=0, atol=1e-6)
    lo = np.array([t.f_min for t in vehicle.thrusters])
    hi = np.array([t.f_max for t in vehicle.thrusters])
    assert np.all(act.forces >= lo - 1e-12) and np.all(act.forces <= hi + 1e-12)
    ref = allocate(np.array([1e4, 0, 0, 0, 0, 0.0]), Allocator.from_vehicle(vehicle))
    np.testing.assert_allclose(out, vehicle.B_config @ ref.forces, rtol=0, atol=1e-12)


def test_the_motor_lag_gives_the_hand_worked_mean_forces(vehicle) -> None:  # type: ignore[no-untyped-def]
    # T_m = T: from rest under a held command f_c, the mean force over the first period is
    # f_c (1 - (1 - e^-1)) = f_c e^-1, the force at its end f_c (1 - e^-1); over the second,
    # f_c + (f_1 - f_c)(1 - e^-1) = f_c (1 - e^-1 (1 - e^-1)).
    act = Actuator(ActuationSpec("thrusters", motor_time_constant=T), vehicle, T)
    tau = np.array([10.0, 0.0, 5.0, 0.0, 0.0, 0.0])
    e = math.exp(-1.0)
    first, _ = act.apply(tau)
    np.testing.assert_allclose(first, e * tau, rtol=0, atol=1e-9)
    f_c = allocate(tau, Allocator.from_vehicle(vehicle)).forces
    np.testing.assert_allclose(act.forces, (1 - e) * f_c, rtol=0, atol=1e-12)
    second, _ = act.apply(tau)
    np.testing.assert_allclose(second, (1 - e * (1 - e)) * tau, rtol=0, atol=1e-9)
    for _ in range(200):
        last, _ = act.apply(tau)
    np.testing.assert_allclose(last, tau, rtol=0, atol=1e-9)  # it settles on the command


@pytest.mark.parametrize(("table", "message"), [
    ({"model": "rotors"}, "actuation.model: expected one of axis, thrusters"),
    ({"modle": "axis"}, "actuation.modle: unknown key"),
    ({"model": "thrusters", "motor_time_constant": -1}, "actuation.motor_time_constant: expected"),
    ({"motor_time_constant": 0.05}, "actuation.motor_time_constant: applies to model = 'thr"),
])  # fmt: skip
def test_bad_actuation_tables_are_refused_naming_the_field(
    table: dict[str, object], message: str
) -> None:
    with pytest.raises(ConfigError, match="^f.toml: " + message):
        actuation_from_dict(table, "f.toml")
