"""ArduSub's arithmetic in ardusub_sim.firmware, pinned by values worked out by hand from the
firmware source (ardusub_sim/SOURCES.md names each file and commit)."""

from __future__ import annotations

import pytest

from ardusub_sim import firmware as fw

OLD, MID, NEW = (fw.FEATURES[g] for g in fw.Generation)


def test_joystick_channels() -> None:
    # joystick.cpp: rpyScale 0.4 g, throttleScale 0.8 g JS_THR_GAIN, throttleBase int(1500 - 500 s)
    # g = 1: ch3 = int(750 * 0.8 + 1100) = 1700, ch4 = int(250 * 0.4 + 1500) = 1600,
    # ch5 = 1000 * 0.4 + 1500 = 1900, ch6 = int(-500 * 0.4 + 1500) = 1300; ch1, ch2 the trims.
    assert fw.manual_control_channels(
        1000, -500, 750, 250, gain=1.0, thr_gain=1.0, features=MID
    ) == (1500, 1500, 1700, 1600, 1900, 1300)
    # g = 0.5: base int(1500 - 200) = 1300; z 499 -> int(1499.6) = 1499 but z 501 -> 1500:
    # truncation, not rounding; x 1000 -> 1700 (half authority).
    assert fw.manual_control_channels(1000, 0, 499, 0, gain=0.5, thr_gain=1.0, features=MID) == (
        1500,
        1500,
        1499,
        1500,
        1700,
        1500,
    )
    assert fw.manual_control_channels(0, 0, 501, 0, gain=0.5, thr_gain=1.0, features=MID)[2] == 1500
    # JS_THR_GAIN 0.5 at g = 1: throttleScale 0.4, z 1000 -> int(400 + 1300) = 1700
    assert (
        fw.manual_control_channels(0, 0, 1000, 0, gain=1.0, thr_gain=0.5, features=MID)[2] == 1700
    )
    # x -3 -> int(1498.8) = 1498; clamped to 1100..1900
    assert fw.manual_control_channels(-3, 5000, 500, 0, gain=1.0, thr_gain=1.0, features=MID)[
        4:
    ] == (1498, 1900)


def test_s_and_t_drive_pitch_and_roll_in_us_without_the_gain_where_the_firmware_has_them() -> None:
    # newer joystick.cpp: ch1 = s + pitchTrim + 1500, ch2 = t + rollTrim + 1500 (no rpyScale)
    args = {"gain": 0.5, "thr_gain": 1.0, "s": 200, "t": -400, "extensions": 3}
    assert fw.manual_control_channels(0, 0, 500, 0, features=NEW, **args)[:2] == (1700, 1100)
    assert fw.manual_control_channels(0, 0, 500, 0, features=MID, **args)[:2] == (1500, 1500)
    assert fw.manual_control_channels(0, 0, 500, 0, features=NEW, **{**args, "extensions": 0}
                                      )[:2] == (1500, 1500)  # fmt: skip


def test_norm_input() -> None:
    # RC_Channel::norm_input: (in - trim) / (max - trim) above, / (trim - min) below
    assert fw.norm_input(1700, 1100, 1900, 1500) == 0.5
    assert fw.norm_input(1300, 1100, 1900, 1500) == -0.5
    assert fw.norm_input(1500, 1100, 1900, 1100) == 0.5
    assert fw.norm_input(1000, 1100, 1900, 1100) == 0.0  # min >= trim: 0 below the trim
    assert fw.norm_input(2000, 1100, 1900, 1500) == 1.0


@pytest.mark.parametrize(("features", "trim", "throttle"), [
    (MID, 1100, 0.0),   # norm 0.5 -> 2 (0.5 - 0.5) = 0
    (MID, 1500, -1.0),  # norm 0 -> 2 (0 - 0.5) = -1: the 1500 us the README asked for dives
    (NEW, 1500, 0.0),   # (0 + 1) / 2 = 0.5 -> 0
    (NEW, 1100, 0.5),   # (0.5 + 1) / 2 = 0.75 -> 0.5
])  # fmt: skip
def test_throttle_neutral_per_generation(features: fw.Features, trim: float,
                                         throttle: float) -> None:  # fmt: skip
    p = fw.default_params(fw.Generation.V4_1) | {"RC3_TRIM": trim}
    assert fw.manual_mode_inputs([1500] * 6, p, features) == (0.0, 0.0, 0.0, throttle, 0.0, 0.0)


def test_wrong_throttle_trim_runs_the_four_vertical_thrusters_at_full_scale() -> None:
    p = fw.default_params(fw.Generation.V4_1) | {"RC3_TRIM": 1500}
    out = fw.vectored_6dof(fw.manual_mode_inputs([1500] * 6, p, MID), [1.0] * 8)
    assert out == (0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0)  # throttle factor -1 times -1
    assert [fw.motor_pwm(o, 1100, 1900, MID) for o in out] == [1500] * 4 + [1900] * 4


def test_manual_mode_channel_order_and_yaw_scale() -> None:
    p = fw.default_params(fw.Generation.V4_6) | {"ACRO_YAW_P": 2.25}
    # channels 1 pitch, 2 roll, 3 throttle, 4 yaw, 5 forward, 6 lateral; yaw x 2.25 / 4.5
    ch = [1700, 1300, 1500, 1900, 1600, 1450]
    assert fw.manual_mode_inputs(ch, p, NEW) == (-0.5, 0.5, 0.5, 0.0, 0.25, -0.125)


def test_vectored_6dof_normalises_each_group_and_applies_the_direction_inside() -> None:
    # horizontal: forward 1, lateral 1 -> M1 -1 + 1 = 0, M2 -2, M3 2, M4 0; divided by 2
    assert fw.vectored_6dof((0, 0, 0, 0, 1, 1), [1.0] * 8)[:4] == (0.0, -1.0, 1.0, 0.0)
    # vertical: roll, pitch, throttle 0.5 -> M5 -0.5, M6 -1.5, M7 0.5, M8 -0.5; divided by 1.5
    out = fw.vectored_6dof((0.5, 0.5, 0, 0.5, 0, 0), [1.0] * 8)
    assert out[4:] == pytest.approx((-1 / 3, -1.0, 1 / 3, -1 / 3), abs=1e-15)
    # MOT_2_DIRECTION -1 flips motor 2's output, after the normalisation
    assert fw.vectored_6dof((0, 0, 0, 0, 1, 1), [1.0, -1.0] + [1.0] * 6)[:4] == (0.0, 1.0, 1.0, 0.0)
    # both groups add, then the clamp: yaw 1 + forward 1 on M4 -> 2 -> (yfl max 2) 1
    assert fw.vectored_6dof((0, 0, 1, 0, 1, 0), [1.0] * 8)[:4] == (0.0, -1.0, 0.0, 1.0)


def test_pwm_per_generation() -> None:
    # older: constrain_int16(1500 + 400 out, MIN, MAX); 1/3 -> int(1633.33) = 1633
    assert fw.motor_pwm(1 / 3, 1100, 1900, MID) == 1633
    assert fw.motor_pwm(-1 / 3, 1100, 1900, MID) == 1366
    assert fw.motor_pwm(1.0, 1100, 1950, MID) == 1900  # 400 us a unit, whatever MAX says
    assert fw.motor_pwm(1.0, 1100, 1800, MID) == 1800  # but clamped to it
    # newer: 1500 + out (MAX - 1500) or (1500 - MIN)
    assert fw.motor_pwm(0.5, 1100, 1950, NEW) == 1725
    assert fw.motor_pwm(-0.5, 1100, 1950, NEW) == 1300


def test_thrust_linearisation_and_slew() -> None:
    # ((e - 1) + sqrt((1 - e)^2 + 4 e t)) / (2 e), e 0.65, t 0.5: (-0.35 + sqrt(1.4225)) / 1.3
    assert fw.thrust_to_actuator(0.5, 0.65, 0.0, 1.0) == pytest.approx(0.648220034, abs=1e-9)
    assert fw.thrust_to_actuator(0.5, 0.0, 0.0, 1.0) == 0.5
    assert fw.thrust_to_actuator(0.5, 0.0, 0.1, 0.9) == pytest.approx(0.5)  # 0.1 + 0.8 x 0.5
    # slew: 0.5 s per full scale at dt 0.01 -> 0.02 a period; a sign change goes through zero
    assert fw.slew(0.0, 1.0, 0.01, 0.5, 0.0) == pytest.approx(0.02)
    assert fw.slew(0.5, -0.5, 0.01, 0.5, 0.5) == pytest.approx(0.48)
    assert fw.slew(0.3, -0.5, 0.01, 0.0, 0.0) == -0.5  # off


def test_boot_gain_and_gain_buttons() -> None:
    p = fw.default_params(fw.Generation.V4_1)  # JS_GAIN_DEFAULT 0.5, MIN 0.25, MAX 1, STEPS 4
    assert fw.boot_gain(p) == 0.5
    # a default outside [min, max] with 4 steps: min + (4 // 2 - 1)(max - min)/3 = 0.5
    assert fw.boot_gain(p | {"JS_GAIN_DEFAULT": 1.5, "JS_GAIN_MIN": 0.1}) == pytest.approx(0.4)
    assert fw.gain_step(0.5, p, up=True) == 0.75
    assert fw.gain_step(1.0, p, up=True) == 1.0
    assert fw.gain_step(0.25, p, up=False) == 0.25


def test_version_encoding_and_parameter_names_per_generation() -> None:
    assert fw.flight_sw_version(fw.Generation.V4_1) == (4 << 24) | (1 << 16) | (2 << 8) | 255
    assert "SYSID_MYGCS" in fw.default_params(fw.Generation.V4_0)
    new = fw.default_params(fw.Generation.V4_6)
    assert "MAV_GCS_SYSID" in new and "SYSID_MYGCS" not in new and "MOT_THST_EXPO" in new
    assert fw.default_params(fw.Generation.V4_0)["RC3_TRIM"] == 1100
    assert new["RC3_TRIM"] == 1500
