"""Blue Robotics T200 thruster: bollard thrust against ESC pulse width.

Data: Blue Robotics T200 performance workbook (September 2019; docs/design-notes.md),
1 kgf = 9.80665 N. The 16 V table is measured; the 12 V table is the 16 V shape scaled to the
12 V maxima (+3.714 / -2.917 kgf) with the 12 V dead band (1464-1536 us). Other voltages
interpolate the maxima linearly between the two tables (and extrapolate, clamped to 10-20 V).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from interfaces.arrays import Vec
from interfaces.errors import ConfigError

__all__ = ["KGF", "PWM_NEUTRAL", "T200Curve", "t200_curve"]

KGF = 9.80665
"""Newtons per kilogram-force."""
PWM_NEUTRAL = 1500.0
"""ESC pulse width for zero thrust, us."""

_PWM_16V = np.array(
    [1100, 1140, 1200, 1260, 1300, 1340, 1400, 1440, 1460, 1468, 1472, 1500,
     1528, 1532, 1540, 1560, 1600, 1660, 1700, 1760, 1800, 1860, 1900],
    dtype=np.float64,
)  # fmt: skip
_KGF_16V = np.array(
    [-4.069, -3.656, -2.708, -1.941, -1.438, -1.021, -0.481, -0.181, -0.068, -0.036, 0.0, 0.0,
     0.0, 0.041, 0.077, 0.218, 0.603, 1.279, 1.823, 2.758, 3.420, 4.649, 5.245],
    dtype=np.float64,
)  # fmt: skip
_MAX_16V, _MIN_16V = 5.245, -4.069
_MAX_12V, _MIN_12V = 3.714, -2.917
_DEADBAND_16V = (1472.0, 1528.0)
_DEADBAND_12V = (1464.0, 1536.0)


@dataclass(frozen=True, slots=True)
class T200Curve:
    """Thrust curve at one supply voltage: monotone tables of PWM (us) and thrust (N).

    ``pwm`` and ``force`` run from 1100 us (most reverse) to 1900 us; the dead band, where the
    force is exactly 0, is ``deadband`` (us).
    """

    voltage: float
    pwm: Vec
    force: Vec
    deadband: tuple[float, float]

    @property
    def f_max(self) -> float:
        """Largest forward thrust, N (at 1900 us)."""
        return float(self.force[-1])

    @property
    def f_min(self) -> float:
        """Largest reverse thrust, N, negative (at 1100 us)."""
        return float(self.force[0])

    def pwm_to_force(self, pwm: Vec | float) -> Vec:
        """Thrust in N for pulse widths in us; clamped to the 1100-1900 us table."""
        return np.asarray(np.interp(pwm, self.pwm, self.force), dtype=np.float64)

    def force_to_pwm(self, force: Vec | float) -> Vec:
        """Pulse width (us) giving ``force`` N; 1500 us for exactly 0 N, clamped to the limits.

        Forces between 0 and the first non-zero table entry map to the dead band's edge, so
        any non-zero request leaves the dead band in the right direction.
        """
        f = np.clip(np.asarray(force, dtype=np.float64), self.f_min, self.f_max)
        neg = f < 0.0
        pos = f > 0.0
        out = np.full(f.shape, PWM_NEUTRAL)
        lo, hi = self.deadband
        n_lo = int(np.searchsorted(self.pwm, lo))  # index of the dead band's lower edge
        n_hi = int(np.searchsorted(self.pwm, hi))  # index of its upper edge
        out[neg] = np.interp(f[neg], self.force[: n_lo + 1], self.pwm[: n_lo + 1])
        out[pos] = np.interp(f[pos], self.force[n_hi:], self.pwm[n_hi:])
        return out


def t200_curve(voltage: float = 16.0) -> T200Curve:
    """The T200 curve at ``voltage`` V (10-20 V), scaled from the 16 V workbook table."""
    if not 10.0 <= voltage <= 20.0:
        msg = f"thruster voltage: expected 10 to 20 V, got {voltage!r}"
        raise ConfigError(msg)
    s = (voltage - 12.0) / 4.0  # 0 at 12 V, 1 at 16 V
    f_max = _MAX_12V + s * (_MAX_16V - _MAX_12V)
    f_min = _MIN_12V + s * (_MIN_16V - _MIN_12V)
    lo = _DEADBAND_12V[0] + s * (_DEADBAND_16V[0] - _DEADBAND_12V[0])
    hi = _DEADBAND_12V[1] + s * (_DEADBAND_16V[1] - _DEADBAND_12V[1])
    # Stretch the 16 V PWM axis so its dead band edges land on this voltage's, keeping 1100/1900.
    pwm = _PWM_16V.copy()
    low = np.less_equal(_PWM_16V, _DEADBAND_16V[0])
    high = np.greater_equal(_PWM_16V, _DEADBAND_16V[1])
    pwm[low] = 1100.0 + (_PWM_16V[low] - 1100.0) * (lo - 1100.0) / (_DEADBAND_16V[0] - 1100.0)
    pwm[high] = 1900.0 - (1900.0 - _PWM_16V[high]) * (1900.0 - hi) / (1900.0 - _DEADBAND_16V[1])
    pwm[~low & ~high] = PWM_NEUTRAL
    kgf = np.where(_KGF_16V > 0, _KGF_16V * f_max / _MAX_16V, _KGF_16V * f_min / _MIN_16V)
    return T200Curve(voltage=float(voltage), pwm=pwm, force=kgf * KGF, deadband=(lo, hi))
