"""The in-process closed loop: controller and plant in one Python process, no network.

This is the reference the separate-process run is checked against, and the fastest way to try
gains. The plant holds each wrench over one control period (zero-order hold) and applies only what
the thrusters can give (``physics.actuation``: the vehicle's per-axis wrench limits, or thruster
by thruster with a motor lag). Between the two lie the scenario's
sensors and link (``physics.link``), the same objects plant-service uses: the controller sees
the measured, delayed state, skips the steps whose state is lost, and its commands reach the
vehicle through the wrench path.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from dp_service.configs import load_controller_config
from dp_service.controller import ControllerConfig, Estimates, step
from dp_service.predictor import predict, predictor_periods
from hil.metrics import RunMetrics
from physics.actuation import Actuator
from physics.link import channels
from physics.scenario import Scenario
from physics.vehicle import VehicleParams, load_vehicle
from plant_service.integrate import PeriodStepper

__all__ = ["SimResult", "simulate"]


@dataclass(frozen=True, slots=True)
class SimResult:
    """Time series of one run, sampled at the control rate.

    t (N,) s; eta (N, 7), nu (N, 6): the true state; eta_meas, nu_meas: the state the controller
    saw at step k (NaN where it was lost; the true state itself with ideal sensors and link);
    eta_d (N, 7); tau (N, 6) applied body wrench N, N m; theta_hat (N, 12); tau_d_hat (N, 6);
    singular (N,) bool; saturated (N,) bool (any axis).
    """

    scenario: Scenario
    t: npt.NDArray[np.float64]
    eta: npt.NDArray[np.float64]
    nu: npt.NDArray[np.float64]
    eta_d: npt.NDArray[np.float64]
    tau: npt.NDArray[np.float64]
    theta_hat: npt.NDArray[np.float64]
    tau_d_hat: npt.NDArray[np.float64]
    singular: npt.NDArray[np.bool_]
    saturated: npt.NDArray[np.bool_]
    wall_time_s: float
    eta_meas: npt.NDArray[np.float64]
    nu_meas: npt.NDArray[np.float64]

    def metrics(self) -> RunMetrics:
        """Errors and settling times after the last setpoint change."""
        sc = self.scenario
        return RunMetrics.compute(
            self.t, self.eta, self.eta_d, t_from=sc.setpoints[-1].t,
            position_tol=sc.position_tol_m, attitude_tol_deg=sc.attitude_tol_deg,
        )  # fmt: skip


def simulate(
    scenario: Scenario,
    *,
    controller: ControllerConfig | None = None,
    plant: VehicleParams | None = None,
) -> SimResult:
    """Run ``scenario`` in process; ``controller``/``plant`` override the scenario's files."""
    cfg = controller or load_controller_config(scenario.controller)
    veh = plant or load_vehicle(scenario.vehicle)
    n = scenario.steps + 1
    dt = 1.0 / scenario.rate_hz
    t = np.arange(n, dtype=np.float64) * dt
    eta = np.empty((n, 7))
    nu = np.empty((n, 6))
    eta_d = np.empty((n, 7))
    tau = np.zeros((n, 6))
    theta_hat = np.empty((n, 12))
    tau_d_hat = np.empty((n, 6))
    singular = np.zeros(n, dtype=bool)
    saturated = np.zeros(n, dtype=bool)
    x_meas = np.full((n, 13), np.nan)
    x = np.concatenate([scenario.eta0, scenario.nu0])
    est = Estimates.zero()
    state_ch, wrench_ch = channels(scenario.link, scenario.sensors, scenario.rate_hz, scenario.seed)
    period_ns = round(1e9 / scenario.rate_hz)
    actuator = Actuator(scenario.actuation, veh, period_ns / 1e9)
    # one period as plant-service steps it (its period from the integer ns one)
    plant_step = PeriodStepper(veh, scenario.current, period_ns / 1e9, h=scenario.plant_step)
    k_last = -1
    n_pred = predictor_periods(cfg.predictor_delay, scenario.rate_hz)
    sent: deque[npt.NDArray[np.float64]] = deque([np.zeros(6)] * n_pred, maxlen=n_pred or 1)
    t0 = time.perf_counter()
    for k in range(n):
        eta[k], nu[k] = x[:7], x[7:]
        eta_d[k] = scenario.setpoint_at(t[k])
        theta_hat[k], tau_d_hat[k] = est.theta_hat, est.tau_d_hat
        y = state_ch.measure(k, x)
        tau_k = None
        if y is not None:
            x_meas[k] = y
            # dt as dp-service takes it from the stamps (k periods), clamped to 5 periods
            gap = k - k_last
            dt_k = dt if k_last < 0 or gap == 1 else min(gap * period_ns / 1e9, 5 * dt)
            if n_pred:  # the delay guard: the law sees the state its wrench will meet
                for _ in range(gap - 1 if k_last >= 0 else 0):  # no state, no new command: held
                    sent.append(sent[-1])
                y = predict(cfg.M, est.theta_hat, est.tau_d_hat, y, sent, dt)
            k_last = k
            tau_k, est, diag = step(cfg, est, y[:7], y[7:], eta_d[k], dt_k)
            if n_pred:
                sent.append(tau_k)
            singular[k] = diag.singular
            saturated[k] = bool(np.any(diag.saturated))
        tau_in = wrench_ch.deliver(k, tau_k)
        tau_applied, cut = actuator.apply(tau_in)
        tau[k] = tau_applied
        saturated[k] |= cut
        if k + 1 < n:
            x = np.asarray(plant_step.advance(x, tau_applied), dtype=np.float64)
    return SimResult(
        scenario=scenario, t=t, eta=eta, nu=nu, eta_d=eta_d, tau=tau, theta_hat=theta_hat,
        tau_d_hat=tau_d_hat, singular=singular, saturated=saturated,
        wall_time_s=time.perf_counter() - t0, eta_meas=x_meas[:, :7], nu_meas=x_meas[:, 7:],
    )  # fmt: skip
