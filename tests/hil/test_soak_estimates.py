"""Soak: noisy station keeping in process, the estimates stay physical with the projection.

Not in the default run (``make soak``). The ``current`` scenario (0.2 m/s current) with the
sensor noise and rates of the ``tether`` scenario, 30 minutes (DP_HIL_SOAK_SECONDS), in the
in-process loop: under the shipped tether controller's projection every damping estimate stays in
[theta_min, theta_max] (physical: >= 0) and the disturbance estimate in its box, while the
vehicle keeps station; the bare law's estimates are printed next to them for comparison.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

from dp_service.configs import load_controller_config
from hil.metrics import attitude_errors_deg, position_errors
from hil.sim import simulate
from physics.scenario import load_scenario

pytestmark = pytest.mark.soak


def test_thirty_noisy_minutes_keep_the_estimates_bounded_and_physical() -> None:
    seconds = float(os.environ.get("DP_HIL_SOAK_SECONDS", "1800"))
    sc = dataclasses.replace(load_scenario("current"), duration=seconds,
                             sensors=load_scenario("tether").sensors, seed=3)  # fmt: skip
    tether = load_controller_config("bluerov2_heavy_tether")
    projected = tether.__reduce__()[0](predictor_delay=0.0)  # no link delay here: no guard
    bare = load_controller_config("bluerov2_heavy")
    runs = {"bare": simulate(sc, controller=bare), "projected": simulate(sc, controller=projected)}
    for name, r in runs.items():
        k = r.t >= 60.0
        e_p = position_errors(r.eta[k], r.eta_d[k])
        e_q = attitude_errors_deg(r.eta[k], r.eta_d[k])
        print(f"{name}: {seconds:g} s, theta_hat min {r.theta_hat.min(axis=0).round(3).tolist()}"
              f" max {r.theta_hat.max(axis=0).round(3).tolist()}; final "
              f"{r.theta_hat[-1].round(3).tolist()}; tau_d_hat final "
              f"{r.tau_d_hat[-1].round(2).tolist()} (max |.| {np.abs(r.tau_d_hat).max():.2f});"
              f" position RMS {np.sqrt(np.mean(e_p**2)):.4f}"
              f" m, attitude RMS {np.sqrt(np.mean(e_q**2)):.3f} deg")  # fmt: skip
    r = runs["projected"]
    assert tether.theta_min is not None and tether.theta_max is not None
    assert tether.tau_d_max is not None
    assert np.all(r.theta_hat >= tether.theta_min) and np.all(r.theta_hat <= tether.theta_max)
    assert np.all(np.abs(r.tau_d_hat) <= tether.tau_d_max)
    k = r.t >= 60.0
    assert np.sqrt(np.mean(position_errors(r.eta[k], r.eta_d[k]) ** 2)) < 0.05
    assert np.sqrt(np.mean(attitude_errors_deg(r.eta[k], r.eta_d[k]) ** 2)) < 1.0
