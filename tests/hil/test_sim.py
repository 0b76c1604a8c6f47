"""Closed loop on the BlueROV2 Heavy plant, in process: the headline case and no gimbal lock."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.sim import simulate
from physics.quaternion import quat_angle, quat_from_euler
from physics.scenario import Scenario, load_scenario


def _scenario(rpy0: list[float], rpy_d: list[float], *, p0: list[float] | None = None,
              duration: float = 25.0) -> Scenario:  # fmt: skip
    return Scenario.from_dict({
        "name": "t", "duration": duration,
        "initial": {"position": p0 or [0.0, 0.0, 0.0], "rpy_deg": rpy0},
        "setpoints": [{"t": 0.0, "position": [0.0, 0.0, 0.0], "rpy_deg": rpy_d}],
    })  # fmt: skip


def test_headline_pitch90_meets_the_issue_targets() -> None:
    res = simulate(load_scenario("pitch90"))
    m = res.metrics()
    assert m.finite
    assert not res.singular.any()
    assert m.attitude_settling_s is not None and m.attitude_settling_s < 5.0
    assert m.position_settling_s is not None and m.position_settling_s < 15.0
    assert m.final_attitude_error_deg < 0.05
    assert m.final_position_error_m < 1e-3
    # the damping was unknown: Theta_hat started at zero and moved
    assert np.all(res.theta_hat[0] == 0.0)
    assert np.abs(res.theta_hat[-1]).max() > 0.0
    # and the thrusters were the limit: applied wrench never outside them
    from physics.vehicle import load_vehicle

    v = load_vehicle("bluerov2_heavy")
    assert (res.tau >= v.tau_min - 1e-12).all() and (res.tau <= v.tau_max + 1e-12).all()


@pytest.mark.parametrize(
    ("rpy0", "rpy_d"),
    [
        ([0.0, 0.0, 0.0], [90.0, 0.0, 0.0]),  # 90 deg roll
        ([0.0, 0.0, 0.0], [0.0, -90.0, 0.0]),  # -90 deg pitch
        ([0.0, 0.0, 0.0], [0.0, 0.0, 170.0]),  # 170 deg away (yaw)
        ([0.0, 90.0, 0.0], [0.0, 90.0, 60.0]),  # yaw while at 90 deg pitch: gimbal lock for Euler
        ([10.0, 20.0, 30.0], [-100.0, -40.0, -120.0]),
    ],
)
def test_no_gimbal_lock_attitudes_converge(rpy0: list[float], rpy_d: list[float]) -> None:
    sc = _scenario(rpy0, rpy_d)
    res = simulate(sc)
    q_d = quat_from_euler(*np.radians(rpy_d))
    start = math.degrees(quat_angle(res.eta[0, 3:], q_d))
    end = math.degrees(quat_angle(res.eta[-1, 3:], q_d))
    assert np.isfinite(res.tau).all()
    assert start > 30.0
    assert end < 0.5, f"{rpy0} -> {rpy_d}: {start:.1f} deg became {end:.3f} deg"
    assert np.linalg.norm(res.eta[-1, :3]) < 0.05


def test_attitude_170_deg_away_in_a_tilted_axis_converges() -> None:
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    ang = math.radians(170.0)
    q0 = [math.cos(ang / 2), *(math.sin(ang / 2) * axis)]
    sc = _scenario([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], duration=30.0)
    import dataclasses

    sc = dataclasses.replace(sc, eta0=np.array([0.0, 0.0, 0.0, *q0]))
    res = simulate(sc)
    errs = np.degrees([quat_angle(e[3:], np.array([1.0, 0, 0, 0])) for e in res.eta])
    assert errs[0] == pytest.approx(170.0, abs=1e-6)
    assert errs[-1] < 0.5
    assert np.isfinite(res.tau).all()


def test_q_d_and_minus_q_d_give_the_same_closed_loop() -> None:
    sc = _scenario([0.0, 0.0, 0.0], [0.0, 45.0, 30.0], duration=2.0)
    import dataclasses

    sp = sc.setpoints[0]
    flipped = dataclasses.replace(sp, eta_d=np.concatenate([sp.eta_d[:3], -sp.eta_d[3:]]))
    sc2 = dataclasses.replace(sc, setpoints=(flipped,))
    a, b = simulate(sc), simulate(sc2)
    np.testing.assert_allclose(a.tau, b.tau, rtol=0, atol=1e-9)
