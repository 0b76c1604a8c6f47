"""The tether variants of the built-in scenarios, in process: each is its base scenario with the
link, sensors, thrusters and controller of ``tether``, and the guarded controller holds it.

The default run checks the variants' make-up and their first seconds; the full runs (every tether
scenario settles inside its bands, and pitch90_tether meets the issue's target of < 0.5 deg and
< 2 cm RMS with 100 ms of loop delay) are soaks (``make soak``): some 10 s of CPU each.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hil.metrics import attitude_errors_deg, position_errors
from hil.sim import simulate
from physics.scenario import builtin_scenarios, load_scenario

VARIANTS = ("current", "schedule", "wu_mismatch")


def test_every_builtin_scenario_of_the_issue_has_a_tether_variant() -> None:
    assert {f"{b}_tether" for b in ("pitch90", *VARIANTS)} | {"tether"} <= set(builtin_scenarios())


@pytest.mark.parametrize("base", VARIANTS)
def test_a_variant_is_its_base_scenario_on_the_tether(base: str) -> None:
    b, v, tether = load_scenario(base), load_scenario(f"{base}_tether"), load_scenario("tether")
    # what the vehicle is asked to do is the base scenario's
    assert v.vehicle == b.vehicle and v.duration == b.duration
    np.testing.assert_array_equal(v.current, b.current)
    np.testing.assert_array_equal(v.eta0, b.eta0)
    np.testing.assert_array_equal(v.nu0, b.nu0)
    assert [s.t for s in v.setpoints] == [s.t for s in b.setpoints]
    for sv, sb in zip(v.setpoints, b.setpoints, strict=True):
        np.testing.assert_array_equal(sv.eta_d, sb.eta_d)
    # what lies between vehicle and controller, and the controller, are the tether's
    assert (v.link, v.sensors, v.actuation) == (tether.link, tether.sensors, tether.actuation)
    assert (v.controller, v.rate_hz, v.seed) == (tether.controller, tether.rate_hz, tether.seed)
    assert (v.position_tol_m, v.attitude_tol_deg) == (tether.position_tol_m,
                                                      tether.attitude_tol_deg)  # fmt: skip


@pytest.mark.parametrize(("base", "seconds", "shrink"),
                         [("schedule", 5.0, 0.7), ("wu_mismatch", 5.0, 0.5)])  # fmt: skip
def test_the_first_seconds_on_the_tether_close_the_offset(base: str, seconds: float,
                                                          shrink: float) -> None:  # fmt: skip
    sc = dataclasses.replace(load_scenario(f"{base}_tether"), duration=seconds)
    r = simulate(sc)
    seen = ~np.isnan(r.eta_meas[:, 0])
    assert np.isfinite(r.eta).all() and 0 < int((~seen).sum()) < 0.1 * len(seen)
    assert np.abs(r.eta_meas[seen, :3] - r.eta[seen, :3]).max() > 0.01  # noisy, held, late
    e_p = position_errors(r.eta, r.eta_d)
    assert e_p[-1] < shrink * e_p[0]


def test_the_first_seconds_in_the_current_on_the_tether_stop_the_drift_and_take_it_back() -> None:
    # 0.2 m/s of current: uncontrolled, the vehicle would drift 1.4 m in 7 s; the disturbance
    # estimate takes it up in a few seconds, and the vehicle comes back
    sc = dataclasses.replace(load_scenario("current_tether"), duration=7.0)
    r = simulate(sc)
    e_p = position_errors(r.eta, r.eta_d)
    assert e_p.max() < 0.15 and e_p[-1] < 0.6 * e_p.max()
    assert attitude_errors_deg(r.eta, r.eta_d).max() < sc.attitude_tol_deg


@pytest.mark.soak
@pytest.mark.parametrize("name", ["tether", "pitch90_tether", *(f"{b}_tether" for b in VARIANTS)])
def test_every_tether_scenario_settles_inside_its_bands(name: str) -> None:
    r = simulate(load_scenario(name))
    m = r.metrics()
    print(f"{name}: settles in {m.position_settling_s} s (position), "
          f"{m.attitude_settling_s} s (attitude)")  # fmt: skip
    assert m.finite and m.position_settling_s is not None and m.attitude_settling_s is not None


@pytest.mark.soak
def test_pitch90_on_the_tether_meets_the_rms_target_with_100_ms_of_loop_delay() -> None:
    sc = load_scenario("pitch90_tether")
    assert sc.link.state.delay + sc.link.wrench.delay == pytest.approx(0.1)
    r = simulate(sc)
    after = r.t >= sc.duration / 2  # settled: the second half
    rms_p = float(np.sqrt(np.mean(position_errors(r.eta, r.eta_d)[after] ** 2)))
    rms_q = float(np.sqrt(np.mean(attitude_errors_deg(r.eta, r.eta_d)[after] ** 2)))
    print(f"pitch90_tether, last {sc.duration / 2:g} s: {rms_p * 100:.2f} cm, {rms_q:.3f} deg RMS")
    assert rms_p < 0.02 and rms_q < 0.5
