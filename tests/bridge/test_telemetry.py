"""bridge.telemetry: ATTITUDE_QUATERNION + LOCAL_POSITION_NED (or ODOMETRY) -> VehicleState."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from bridge.config import PositionSource, config_from_dict
from bridge.link import mavutil_v2
from bridge.telemetry import (
    Attitude,
    LocalPosition,
    OdometryFix,
    TelemetryError,
    TelemetryFusion,
    odometry_of,
)
from physics.quaternion import quat_from_euler, rotation_matrix

MS = 1_000_000  # ns


# --- telemetry -> state ---------------------------------------------------------------------------


def _fusion(**kw: Any) -> TelemetryFusion:
    return TelemetryFusion(dataclasses.replace(config_from_dict({}).telemetry, **kw))


def _att(t_ms: int, q: Any = (1.0, 0.0, 0.0, 0.0), w: Any = (0.0, 0.0, 0.0)) -> Attitude:
    return Attitude(t_ms, tuple(float(v) for v in q), tuple(float(v) for v in w))  # type: ignore[arg-type]


def test_state_from_attitude_and_local_position_in_the_body_frame() -> None:
    f = _fusion()
    q = quat_from_euler(0.1, 0.4, 1.2)
    v_n = np.array([0.3, -0.2, 0.1])
    assert f.on_attitude(_att(1000, q), 0) is None  # no position yet
    f.on_local_position(LocalPosition(1005, (1.0, 2.0, 3.0), tuple(v_n.tolist())), 1 * MS)  # type: ignore[arg-type]
    st_ = f.on_attitude(_att(1020, q, (0.01, 0.02, 0.03)), 2 * MS)
    assert st_ is not None
    assert st_.stamp_ns == 1020 * MS  # time_boot_ms carried through
    np.testing.assert_allclose(st_.eta, [1.0, 2.0, 3.0, *q], atol=1e-15)
    np.testing.assert_allclose(st_.nu[:3], rotation_matrix(q).T @ v_n, atol=1e-15)
    np.testing.assert_allclose(st_.nu[3:], [0.01, 0.02, 0.03])
    assert (st_.frame_id, st_.child_frame_id) == ("ned", "base_link_frd")


def test_states_are_rate_limited_by_the_autopilot_clock() -> None:
    f = _fusion(state_rate_hz=50.0)
    f.on_local_position(LocalPosition(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), 0)
    out = [f.on_attitude(_att(t), 0) for t in range(0, 200, 10)]  # 100 Hz telemetry
    stamps = [s.stamp_ns // MS for s in out if s is not None]
    assert stamps == list(range(0, 200, 20))


def test_an_autopilot_reboot_keeps_stamps_increasing_and_reordering_is_dropped() -> None:
    f = _fusion()
    f.on_local_position(LocalPosition(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), 0)
    a = f.on_attitude(_att(50_000), 0)
    with pytest.raises(TelemetryError) as err:
        f.on_attitude(_att(49_990), 0)  # 10 ms back: a reordered datagram
    assert err.value.reason == "telemetry_out_of_order"
    b = f.on_attitude(_att(100), 0)  # 50 s back: rebooted; continues at 50 001 ms
    c = f.on_attitude(_att(120), 0)
    d = f.on_attitude(_att(140), 0)
    assert a is not None and b is None and c is not None and d is not None  # b: rate limit
    assert (a.stamp_ns, c.stamp_ns, d.stamp_ns) == (50_000 * MS, 50_021 * MS, 50_041 * MS)
    assert f.reboots == 1


@pytest.mark.parametrize(
    ("att", "reason"),
    [
        (_att(0, (1.0, 0.0, 0.0, 0.1)), "bad_quaternion"),
        (_att(0, (math.nan, 0.0, 0.0, 0.0)), "non_finite_telemetry"),
        (_att(0, w=(0.0, math.inf, 0.0)), "non_finite_telemetry"),
    ],
)
def test_bad_attitude_is_rejected_with_a_reason(att: Attitude, reason: str) -> None:
    with pytest.raises(TelemetryError) as err:
        _fusion().on_attitude(att, 0)
    assert err.value.reason == reason


def test_odometry_wins_while_fresh_then_local_position_takes_over() -> None:
    f = _fusion(position_source=PositionSource.AUTO, odometry_timeout=1.0)
    q = quat_from_euler(0.0, 0.0, math.pi / 2)  # heading east
    f.on_local_position(LocalPosition(0, (1.0, 1.0, 1.0), (0.0, 1.0, 0.0)), 0)
    f.on_odometry(OdometryFix(0, (5.0, 6.0, 7.0), (0.5, 0.0, 0.0), v_in_body=True), 0)
    s1 = f.on_attitude(_att(100, q), 500 * MS)
    assert s1 is not None
    np.testing.assert_allclose(s1.eta[:3], [5.0, 6.0, 7.0])
    np.testing.assert_allclose(s1.nu[:3], [0.5, 0.0, 0.0])  # body frame as given
    f.on_local_position(LocalPosition(1500, (1.0, 1.0, 1.0), (0.0, 1.0, 0.0)), 1500 * MS)
    s2 = f.on_attitude(_att(1600, q), 1600 * MS)  # ODOMETRY 1.6 s old: stale
    assert s2 is not None
    np.testing.assert_allclose(s2.eta[:3], [1.0, 1.0, 1.0])
    np.testing.assert_allclose(s2.nu[:3], [1.0, 0.0, 0.0], atol=1e-15)  # NED east = body forward
    only_lp = _fusion(position_source=PositionSource.LOCAL_POSITION_NED)
    only_lp.on_odometry(OdometryFix(0, (5.0, 6.0, 7.0), (0.5, 0.0, 0.0), True), 0)
    assert only_lp.on_attitude(_att(100), 0) is None


def test_odometry_frames_other_than_ned_and_frd_are_refused() -> None:
    mav = mavutil_v2().mavlink
    args = dict(time_usec=0, x=0, y=0, z=0, q=[1, 0, 0, 0], vx=0, vy=0, vz=0, rollspeed=0,
                pitchspeed=0, yawspeed=0, pose_covariance=[0.0] * 21,
                velocity_covariance=[0.0] * 21)  # fmt: skip
    ok = odometry_of(mav.MAVLink_odometry_message(frame_id=1, child_frame_id=12, **args))
    assert ok.v_in_body
    with pytest.raises(TelemetryError, match="frame_id: expected MAV_FRAME_LOCAL_NED"):
        odometry_of(mav.MAVLink_odometry_message(frame_id=20, child_frame_id=12, **args))
    with pytest.raises(TelemetryError, match="child_frame_id"):
        odometry_of(mav.MAVLink_odometry_message(frame_id=1, child_frame_id=8, **args))
