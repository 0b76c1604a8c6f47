"""dp_service.predictor: the delay guard's state prediction, against hand-worked motions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dp_service.config import ControllerConfig
from dp_service.configs import load_controller_config
from dp_service.predictor import predict, predictor_periods
from interfaces.errors import ConfigError

M = np.diag([10.0, 12.0, 14.0, 0.5, 0.6, 0.7])
DT = 0.01


def _rest() -> np.ndarray:
    x = np.zeros(13)
    x[3] = 1.0
    return x


def test_without_wrenches_sent_it_is_the_measured_state() -> None:
    x = _rest()
    out = predict(M, np.zeros(12), np.zeros(6), x, [], DT)
    assert np.array_equal(out, x) and out is not x


def test_a_held_surge_force_from_rest_moves_it_as_a_t2_over_2() -> None:
    # no damping, no rotation: u = a t, x = a t^2 / 2 with a = X / m, exact for RK4
    tau = np.array([5.0, 0, 0, 0, 0, 0])
    sent = [tau] * 7
    x = _rest()
    out = predict(M, np.zeros(12), np.zeros(6), x, sent, DT)
    t, a = 7 * DT, 5.0 / 10.0
    np.testing.assert_allclose(out[0], 0.5 * a * t * t, rtol=1e-12)
    np.testing.assert_allclose(out[7], a * t, rtol=1e-12)
    np.testing.assert_allclose(out[[1, 2, 8, 9, 10, 11, 12]], 0.0, atol=1e-15)
    assert np.array_equal(x, _rest()) and np.array_equal(tau, [5.0, 0, 0, 0, 0, 0])


def test_the_damping_and_disturbance_estimates_enter_as_in_the_law() -> None:
    # heave with linear damping d and a disturbance estimate: w -> (Z + tau_d) / d (1 - e^(-d t/m))
    theta = np.zeros(12)
    theta[4] = 20.0  # d_lin of heave
    tau_d = np.array([0, 0, 3.0, 0, 0, 0])
    out = predict(M, theta, tau_d, _rest(), [np.array([0, 0, 7.0, 0, 0, 0])] * 20, DT)
    t = 20 * DT
    expected = (7.0 + 3.0) / 20.0 * (1.0 - math.exp(-20.0 * t / 14.0))
    np.testing.assert_allclose(out[9], expected, rtol=1e-8)


def test_a_held_yaw_rate_turns_the_quaternion_by_rate_times_time() -> None:
    x = _rest()
    x[12] = 0.5  # r, rad/s; no wrench, no damping: it keeps turning
    out = predict(M, np.zeros(12), np.zeros(6), x, [np.zeros(6)] * 10, DT)
    psi = 2.0 * math.atan2(out[6], out[3])
    np.testing.assert_allclose(psi, 0.5 * 10 * DT, rtol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(out[3:7]), 1.0, rtol=1e-15)


def test_the_delay_is_whole_periods_and_the_shipped_default_has_no_guard() -> None:
    assert predictor_periods(0.14, 50.0) == 7 and predictor_periods(0.0, 100.0) == 0
    assert load_controller_config("bluerov2_heavy").predictor_delay == 0.0
    assert load_controller_config("bluerov2_heavy_tether").predictor_delay == 0.14


@pytest.mark.parametrize("bad", [-0.1, 1.5, True, "0.1"])
def test_a_bad_predictor_delay_is_refused_naming_the_field(bad: object, tmp_path) -> None:  # type: ignore[no-untyped-def]
    base = load_controller_config("bluerov2_heavy").source
    with open(base) as f:
        text = f.read().replace("eta_e_min = 0.05",
                                         f"eta_e_min = 0.05\npredictor_delay = {bad!r}".replace(
                                             "True", "true").replace("'", '"'))  # fmt: skip
    p = tmp_path / "c.toml"
    p.write_text(text.replace('vehicle = "bluerov2_heavy"', 'vehicle = "bluerov2_heavy"', 1))
    with pytest.raises(ConfigError, match=r"\[guards\] predictor_delay: expected a delay in"):
        ControllerConfig.from_toml(p)


def test_a_diverging_prediction_gives_the_measured_state_never_a_nan() -> None:
    x = _rest()
    x[7:13] = 1e150  # a run that has already diverged
    out = predict(M, np.zeros(12), np.zeros(6), x, [np.full(6, 1e300)] * 5, DT)
    assert np.array_equal(out, x)
