"""physics.t200: the Blue Robotics T200 curve, its dead band, voltages and round trips."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from interfaces.errors import ConfigError
from physics.t200 import KGF, PWM_NEUTRAL, t200_curve

SETTINGS = settings(max_examples=80, deadline=None)
voltages = st.floats(10.0, 20.0, allow_nan=False)

# Blue Robotics T200 performance workbook, 16 V (docs/design-notes.md).
PWM_16V = [1100, 1140, 1200, 1260, 1300, 1340, 1400, 1440, 1460, 1468, 1472, 1500,
           1528, 1532, 1540, 1560, 1600, 1660, 1700, 1760, 1800, 1860, 1900]  # fmt: skip
KGF_16V = [-4.069, -3.656, -2.708, -1.941, -1.438, -1.021, -0.481, -0.181, -0.068, -0.036, 0, 0,
           0, 0.041, 0.077, 0.218, 0.603, 1.279, 1.823, 2.758, 3.420, 4.649, 5.245]  # fmt: skip


def test_16v_table_is_the_workbook() -> None:
    c = t200_curve(16.0)
    assert KGF == 9.80665
    np.testing.assert_allclose(c.pwm_to_force(np.array(PWM_16V, float)),
                               np.array(KGF_16V) * KGF, rtol=1e-15, atol=0)  # fmt: skip
    assert c.f_max == pytest.approx(5.245 * KGF, rel=1e-15)  # 51.436 N at 1900 us
    assert c.f_min == pytest.approx(-4.069 * KGF, rel=1e-15)  # -39.903 N at 1100 us
    assert c.deadband == (1472.0, 1528.0)
    assert t200_curve().voltage == 16.0


def test_12v_maxima_and_dead_band() -> None:
    c = t200_curve(12.0)
    assert c.f_max == pytest.approx(3.714 * KGF, rel=1e-15)
    assert c.f_min == pytest.approx(-2.917 * KGF, rel=1e-15)
    assert c.deadband == (1464.0, 1536.0)
    assert float(c.pwm_to_force(1900.0)) == pytest.approx(3.714 * KGF, rel=1e-15)
    assert float(c.pwm_to_force(1100.0)) == pytest.approx(-2.917 * KGF, rel=1e-15)
    # The 16 V shape: its 1760 us entry (2.758 kgf) lands at 1900 - 140 * 364 / 372 = 1763.0 us
    # (the PWM axis stretched to the 12 V dead band) with the force scaled to the 12 V maximum.
    p = 1900.0 - 140.0 * 364.0 / 372.0
    assert float(c.pwm_to_force(p)) == pytest.approx(2.758 * 3.714 / 5.245 * KGF, rel=1e-12)


def test_voltages_between_interpolate_the_maxima() -> None:
    c = t200_curve(14.0)
    assert c.f_max == pytest.approx((5.245 + 3.714) / 2 * KGF, rel=1e-12)
    assert c.f_min == pytest.approx((-4.069 - 2.917) / 2 * KGF, rel=1e-12)
    assert c.deadband == (1468.0, 1532.0)


@pytest.mark.parametrize("v", [9.99, 20.01, float("nan")])
def test_voltage_outside_10_to_20_v_is_rejected(v: float) -> None:
    with pytest.raises(ConfigError, match="thruster voltage: expected 10 to 20 V"):
        t200_curve(v)


@pytest.mark.parametrize("voltage", [12.0, 16.0, 18.5])
def test_dead_band_gives_zero_force(voltage: float) -> None:
    c = t200_curve(voltage)
    lo, hi = c.deadband
    pwm = np.linspace(lo, hi, 201)
    np.testing.assert_array_equal(c.pwm_to_force(pwm), np.zeros(201))
    assert float(c.pwm_to_force(lo - 0.5)) < 0.0 < float(c.pwm_to_force(hi + 0.5))
    assert float(c.force_to_pwm(0.0)) == PWM_NEUTRAL
    # Any non-zero request leaves the dead band on its side.
    assert float(c.force_to_pwm(1e-9)) == pytest.approx(hi, abs=1e-6)
    assert float(c.force_to_pwm(-1e-9)) == pytest.approx(lo, abs=1e-6)


@pytest.mark.parametrize("voltage", [10.0, 12.0, 16.0, 20.0])
def test_monotone(voltage: float) -> None:
    c = t200_curve(voltage)
    pwm = np.linspace(1100.0, 1900.0, 8001)
    f = c.pwm_to_force(pwm)
    lo, hi = c.deadband
    assert (np.diff(f) >= 0).all()
    outside = (pwm[1:] <= lo) | (pwm[:-1] >= hi)
    assert (np.diff(f)[outside] > 0).all()  # strictly increasing outside the dead band
    force = np.linspace(c.f_min, c.f_max, 8001)
    force = force[force != 0.0]
    assert (np.diff(c.force_to_pwm(force)) > 0).all()


def test_pwm_stays_in_1100_to_1900_us() -> None:
    c = t200_curve(16.0)
    p = c.force_to_pwm(np.array([-1e6, -40.0, c.f_min, 0.0, c.f_max, 52.0, 1e6]))
    np.testing.assert_allclose(p, [1100, 1100, 1100, 1500, 1900, 1900, 1900], rtol=0, atol=1e-9)
    f = c.pwm_to_force(np.array([900.0, 2100.0]))
    np.testing.assert_allclose(f, [c.f_min, c.f_max], rtol=1e-15)


@SETTINGS
@given(voltages, st.floats(-1.0, 1.0, allow_nan=False))
def test_force_pwm_force_round_trip_is_exact(voltage: float, s: float) -> None:
    c = t200_curve(voltage)
    force = s * (c.f_max if s > 0 else -c.f_min)
    pwm = c.force_to_pwm(force)
    assert 1100.0 <= float(pwm) <= 1900.0
    assert float(c.pwm_to_force(pwm)) == pytest.approx(force, rel=1e-12, abs=1e-12)


@SETTINGS
@given(voltages, st.floats(1100.0, 1900.0, allow_nan=False))
def test_pwm_force_pwm_round_trip_outside_the_dead_band(voltage: float, pwm: float) -> None:
    c = t200_curve(voltage)
    lo, hi = c.deadband
    back = float(c.force_to_pwm(c.pwm_to_force(pwm)))
    if lo <= pwm <= hi:
        assert back == PWM_NEUTRAL
    else:
        assert back == pytest.approx(pwm, abs=1e-9)


def test_curve_functions_do_not_mutate_their_inputs() -> None:
    c = t200_curve(16.0)
    f = np.array([-10.0, 0.0, 10.0])
    p = np.array([1200.0, 1500.0, 1800.0])
    f0, p0 = f.copy(), p.copy()
    c.force_to_pwm(f)
    c.pwm_to_force(p)
    np.testing.assert_array_equal(f, f0)
    np.testing.assert_array_equal(p, p0)
