"""bridge.joystick: MANUAL_CONTROL and RC override values <-> pilot inputs."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest

from bridge.ardusub import (
    FORWARD,
    LATERAL,
    PITCH,
    ROLL,
    THROTTLE,
    VECTORED_6DOF_FACTORS,
    YAW,
    Mixer,
)
from bridge.joystick import (
    ManualControl,
    inputs_from_manual_control,
    inputs_from_rc_override,
    manual_control_from_inputs,
    rc_override_from_inputs,
)
from interfaces.errors import ConfigError


def unit(axis: int, value: float = 1.0) -> npt.NDArray[np.float64]:
    u = np.zeros(6)
    u[axis] = value
    return u


# --- pilot encodings --------------------------------------------------------------------------


def test_rc_override_channels_and_round_trip() -> None:
    u = np.zeros(6)
    u[[ROLL, PITCH, YAW, THROTTLE, FORWARD, LATERAL]] = [0.25, -0.5, 1.0, -1.0, 0.1, 0.0]
    ch = rc_override_from_inputs(u)
    assert ch == (1300, 1600, 1100, 1900, 1540, 1500)  # pitch, roll, throttle, yaw, fwd, lat
    np.testing.assert_allclose(inputs_from_rc_override(ch), u, rtol=0, atol=1e-15)
    assert rc_override_from_inputs(np.full(6, 0.0012)) == (1500,) * 6  # rounds to whole us


def test_manual_control_axes_and_round_trip() -> None:
    u = np.zeros(6)
    u[[FORWARD, LATERAL, THROTTLE, YAW]] = [0.5, -0.25, 0.5, 1.0]
    mc = manual_control_from_inputs(u)
    assert mc == ManualControl(x=500, y=-250, z=750, r=1000)
    np.testing.assert_allclose(inputs_from_manual_control(mc), u, rtol=0, atol=1e-15)
    assert manual_control_from_inputs(unit(THROTTLE, -1.0)).z == 0
    assert manual_control_from_inputs(np.zeros(6)) == ManualControl(0, 0, 500, 0)


def test_manual_control_undoes_the_joystick_gain() -> None:
    # ArduSub scales x by 0.4 gain (us per unit): at gain 0.5, x = 500 is forward 0.25.
    u = unit(FORWARD, 0.25)
    mc = manual_control_from_inputs(u, gain=0.5)
    assert mc.x == 500
    np.testing.assert_allclose(inputs_from_manual_control(mc, gain=0.5), u, rtol=0, atol=1e-15)
    assert manual_control_from_inputs(unit(FORWARD, 0.75), gain=0.5).x == 1000  # saturates


def test_manual_control_cannot_carry_roll_or_pitch() -> None:
    with pytest.raises(ValueError, match="MANUAL_CONTROL carries no roll or pitch"):
        manual_control_from_inputs(unit(ROLL, 0.1))
    with pytest.raises(ValueError, match="gain: expected 0 < gain <= 1"):
        manual_control_from_inputs(np.zeros(6), gain=0.0)


def test_mixer_rejects_bad_frames() -> None:
    with pytest.raises(ConfigError, match="sense: expected"):
        Mixer(sense=np.full(8, 0.5))
    mixed = np.array(VECTORED_6DOF_FACTORS)
    mixed[0, ROLL] = 1.0  # a horizontal motor in the vertical group too
    with pytest.raises(ConfigError, match="every motor in one group only"):
        Mixer(factors=mixed)
