"""Telemetry -> state (pure): ATTITUDE_QUATERNION + LOCAL_POSITION_NED (or ODOMETRY) ->
VehicleState, velocity rotated into the body frame, the autopilot's time_boot_ms carried through
as stamp."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from bridge.config import (
    PositionSource,
    TelemetrySettings,
)
from bridge.mavlink_ids import (
    MAV_FRAME_BODY_FRD,
    MAV_FRAME_LOCAL_NED,
)
from interfaces.messages import VehicleState
from interfaces.validation import QUAT_NORM_TOLERANCE
from physics.quaternion import rotation_matrix

__all__ = [
    "Attitude",
    "LocalPosition",
    "OdometryFix",
    "TelemetryError",
    "TelemetryFusion",
    "attitude_of",
    "local_position_of",
    "odometry_of",
]

log = logging.getLogger("mavlink-bridge")


class TelemetryError(ValueError):
    """A telemetry message that cannot be used; ``reason`` is the counted, stable spelling."""

    def __init__(self, message: str, *, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True, slots=True)
class Attitude:
    """ATTITUDE_QUATERNION: time_boot_ms (ms), q body(FRD)->NED scalar first, body rates rad/s."""

    time_boot_ms: int
    q: tuple[float, float, float, float]
    omega: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class LocalPosition:
    """LOCAL_POSITION_NED: time_boot_ms (ms), NED position (m) and NED velocity (m/s)."""

    time_boot_ms: int
    p_n: tuple[float, float, float]
    v_n: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class OdometryFix:
    """ODOMETRY: time_usec (us), NED position (m), velocity (m/s) in the body (FRD) or NED frame."""

    time_usec: int
    p_n: tuple[float, float, float]
    v: tuple[float, float, float]
    v_in_body: bool


def attitude_of(m: Any) -> Attitude:
    """Attitude from a pymavlink ATTITUDE_QUATERNION (q1..q4 = w, x, y, z)."""
    return Attitude(int(m.time_boot_ms), (float(m.q1), float(m.q2), float(m.q3), float(m.q4)),
                    (float(m.rollspeed), float(m.pitchspeed), float(m.yawspeed)))  # fmt: skip


def local_position_of(m: Any) -> LocalPosition:
    """LocalPosition from a pymavlink LOCAL_POSITION_NED."""
    return LocalPosition(int(m.time_boot_ms), (float(m.x), float(m.y), float(m.z)),
                         (float(m.vx), float(m.vy), float(m.vz)))  # fmt: skip


def odometry_of(m: Any) -> OdometryFix:
    """OdometryFix from a pymavlink ODOMETRY; TelemetryError for frames other than NED/FRD."""
    if int(m.frame_id) != MAV_FRAME_LOCAL_NED:
        msg = (f"ODOMETRY frame_id: expected MAV_FRAME_LOCAL_NED ({MAV_FRAME_LOCAL_NED}), got "
               f"{m.frame_id}")  # fmt: skip
        raise TelemetryError(msg, reason="odometry_frame")
    child = int(m.child_frame_id)
    if child not in (MAV_FRAME_BODY_FRD, MAV_FRAME_LOCAL_NED):
        msg = (f"ODOMETRY child_frame_id: expected MAV_FRAME_BODY_FRD ({MAV_FRAME_BODY_FRD}) or "
               f"MAV_FRAME_LOCAL_NED ({MAV_FRAME_LOCAL_NED}), got {child}")  # fmt: skip
        raise TelemetryError(msg, reason="odometry_frame")
    return OdometryFix(int(m.time_usec), (float(m.x), float(m.y), float(m.z)),
                       (float(m.vx), float(m.vy), float(m.vz)),
                       child == MAV_FRAME_BODY_FRD)  # fmt: skip


_REBOOT_JUMP_MS: Final = 1000
"""time_boot_ms going back by more than this is a reboot of the autopilot, not reordering."""


class TelemetryFusion:
    """Latest attitude + position -> VehicleState, one per new attitude, at most state_rate_hz.

    The state's stamp is the attitude's time_boot_ms in ns (the autopilot's clock, carried
    through). If it jumps back by more than 1 s (the autopilot rebooted) an offset keeps stamps
    increasing; a smaller step back is a reordered datagram and is dropped. Position and
    velocity: ``position_source`` (ODOMETRY when present for ``auto``), not older than
    ``odometry_timeout`` (by arrival), the velocity rotated into the body frame with the newest
    attitude: v_b = R(q)^T v_n (Fossen 2021, Eq. 2.18).
    """

    def __init__(self, settings: TelemetrySettings) -> None:
        self._source = settings.position_source
        self._stale_ns = int(settings.odometry_timeout * 1e9)
        self._min_gap_ms = 0.75 * 1000.0 / settings.state_rate_hz  # tolerate arrival jitter
        self._att: Attitude | None = None
        self._lp: tuple[LocalPosition, int] | None = None
        self._od: tuple[OdometryFix, int] | None = None
        self._last_boot_ms: int | None = None
        self._last_pub_ms: int | None = None
        self._offset_ms = 0
        self.reboots = 0

    def on_local_position(self, lp: LocalPosition, now_ns: int) -> None:
        _finite_or_raise((*lp.p_n, *lp.v_n), "LOCAL_POSITION_NED")
        self._lp = (lp, now_ns)

    def on_odometry(self, od: OdometryFix, now_ns: int) -> None:
        _finite_or_raise((*od.p_n, *od.v), "ODOMETRY")
        self._od = (od, now_ns)

    def on_attitude(self, att: Attitude, now_ns: int) -> VehicleState | None:
        """The state to publish for this attitude, or None (rate limit, no position yet).

        Raises:
            TelemetryError: non-finite values, a quaternion far from unit norm, or a
                reordered (older) attitude.
        """
        _finite_or_raise((*att.q, *att.omega), "ATTITUDE_QUATERNION")
        norm = math.sqrt(sum(c * c for c in att.q))
        if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
            msg = (f"ATTITUDE_QUATERNION q: expected a unit quaternion (norm within "
                   f"{QUAT_NORM_TOLERANCE} of 1), got norm {norm:.6g}")  # fmt: skip
            raise TelemetryError(msg, reason="bad_quaternion")
        t = att.time_boot_ms
        if self._last_boot_ms is not None and t < self._last_boot_ms:
            if self._last_boot_ms - t <= _REBOOT_JUMP_MS:
                msg = f"ATTITUDE_QUATERNION time_boot_ms {t} is before {self._last_boot_ms}"
                raise TelemetryError(msg, reason="telemetry_out_of_order")
            last_stamp = self._last_boot_ms + self._offset_ms
            self._offset_ms = last_stamp + 1 - t
            self.reboots += 1
            log.warning("autopilot time_boot_ms went back from %d to %d ms (reboot?): stamps "
                        "continue from %d ms", self._last_boot_ms, t, last_stamp)  # fmt: skip
        self._last_boot_ms = t
        self._att = att
        stamp_ms = t + self._offset_ms
        if self._last_pub_ms is not None and stamp_ms - self._last_pub_ms < self._min_gap_ms:
            return None
        pos = self._position(now_ns)
        if pos is None:
            return None
        p_n, v, in_body = pos
        q = np.array(att.q) / norm
        v_b = np.array(v) if in_body else rotation_matrix(q).T @ np.array(v)
        self._last_pub_ms = stamp_ms
        return VehicleState(stamp_ns=stamp_ms * 1_000_000, eta=np.array([*p_n, *q.tolist()]),
                            nu=np.array([*v_b.tolist(), *att.omega]))  # fmt: skip

    def _position(
        self, now_ns: int
    ) -> tuple[tuple[float, float, float], tuple[float, float, float], bool] | None:
        fresh_od = self._od is not None and now_ns - self._od[1] <= self._stale_ns
        fresh_lp = self._lp is not None and now_ns - self._lp[1] <= self._stale_ns
        use_od = {PositionSource.ODOMETRY: True, PositionSource.LOCAL_POSITION_NED: False,
                  PositionSource.AUTO: fresh_od}[self._source]  # fmt: skip
        if use_od:
            if not fresh_od or self._od is None:
                return None
            od = self._od[0]
            return od.p_n, od.v, od.v_in_body
        if not fresh_lp or self._lp is None:
            return None
        lp = self._lp[0]
        return lp.p_n, lp.v_n, False


def _finite_or_raise(values: Sequence[float], what: str) -> None:
    if not all(math.isfinite(v) for v in values):
        msg = f"{what}: expected finite numbers, got {list(values)}"
        raise TelemetryError(msg, reason="non_finite_telemetry")
