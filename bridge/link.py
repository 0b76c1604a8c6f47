"""The transport: ``MavlinkLink``, the only code that touches pymavlink connections."""

from __future__ import annotations

import logging
import os
import select
import threading
from collections.abc import Sequence
from typing import Any, Final, Protocol

from bridge.config import (
    MavlinkSettings,
)
from bridge.mappers import (
    ActuatorMessage,
    ManualControlOut,
)
from bridge.mavlink_frames import manual_control_frame, rc_channels_override_frame
from bridge.mavlink_ids import (
    MAV_AUTOPILOT_INVALID,
    MAV_STATE_ACTIVE,
    MAV_TYPE_GCS,
)
from runtime.clock import Clock, MonotonicClock

__all__ = [
    "STALL_S",
    "Link",
    "LinkError",
    "MavlinkLink",
    "mavutil_v2",
]

log = logging.getLogger("mavlink-bridge")


class LinkError(RuntimeError):
    """The MAVLink connection could not be opened or used; the message says which and why."""


class Link(Protocol):
    """What the service needs of a MAVLink connection (MavlinkLink; a fake in tests)."""

    def receive(self, timeout: float) -> list[Any]:
        """Messages that arrived (pymavlink message objects), waiting up to ``timeout`` s."""
        ...

    def send_heartbeat(self) -> None: ...

    def send_actuators(
        self, target: tuple[int, int], messages: Sequence[ActuatorMessage]
    ) -> None: ...

    def send_command(self, target: tuple[int, int], command: int, params: Sequence[float],
                     confirmation: int) -> None: ...  # fmt: skip

    def send_param_request(self, target: tuple[int, int], name: str) -> None:
        """PARAM_REQUEST_READ of ``name``."""
        ...

    def close(self) -> None: ...


def mavutil_v2() -> Any:
    """pymavlink's mavutil with the MAVLink 2 ardupilotmega dialect.

    pymavlink picks its dialect module from the MAVLINK20 environment variable when the dialect
    is set, so it is set here, when a link is opened, and not at import.
    """
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    mavutil.set_dialect("ardupilotmega")
    return mavutil


STALL_S: Final = 0.5
"""A MAVLink receive that returns this much later than its timeout, or comes this long after
the previous one: this process was stopped or starved, and what queued meanwhile is stale."""


class MavlinkLink:
    """A pymavlink connection (udpin, udpout, tcp, serial) speaking MAVLink 2 as a GCS.

    Sends are serialised by a lock (pymavlink's encoder is not thread-safe); MANUAL_CONTROL
    and RC_CHANNELS_OVERRIDE are packed by ``bridge.mavlink_frames`` (the same bytes, sequence
    numbers and counters as pymavlink's ``*_send``) unless the link signs; ``receive`` is
    called from one thread only. After a stall of the process (``STALL_S``: SIGSTOP, a frozen
    VM, swapping) ``receive`` drops every message queued meanwhile instead of returning it:
    seconds-old heartbeats and telemetry would otherwise come out in a burst, published as
    states (the controller answering each) and mistaken for the vehicle's present.
    """

    def __init__(self, settings: MavlinkSettings, *, clock: Clock | None = None) -> None:
        self._mavutil = mavutil_v2()
        try:
            self._conn = self._mavutil.mavlink_connection(
                settings.connection, baud=settings.baud, source_system=settings.system_id,
                source_component=settings.component_id, dialect="ardupilotmega",
                robust_parsing=True,
            )  # fmt: skip
        except (OSError, ValueError) as e:
            msg = f"cannot open MAVLink connection {settings.connection!r}: {e}"
            raise LinkError(msg) from None
        self._mav = self._conn.mav
        self._lock = threading.Lock()
        self._fd: int | None = getattr(self._conn, "fd", None)
        self._clock: Clock = clock or MonotonicClock()
        self._last_ns: int | None = None  # when receive last returned
        self.stalls = 0
        self.dropped_after_stall = 0

    def receive(self, timeout: float) -> list[Any]:
        t_in = self._clock.now_ns()
        try:
            return self._receive(timeout, t_in)
        finally:
            self._last_ns = self._clock.now_ns()

    def _receive(self, timeout: float, t_in: int) -> list[Any]:
        if self._fd is not None:
            try:
                ready, _, _ = select.select([self._fd], [], [], timeout)
            except (OSError, ValueError):
                return []
            if not ready:
                return []
        stall_ns = int(STALL_S * 1e9)
        late = self._clock.now_ns() - t_in - int(timeout * 1e9)
        gap = t_in - self._last_ns if self._last_ns is not None else 0
        if max(late, gap) > stall_ns:
            dropped = 0
            while dropped < 100_000 and self._conn.recv_msg() is not None:
                dropped += 1
            self.stalls += 1
            self.dropped_after_stall += dropped
            log.warning("this process stalled for %.1f s: dropped the %d MAVLink messages queued "
                        "meanwhile", max(late, gap) / 1e9, dropped)  # fmt: skip
            return []
        out: list[Any] = []
        for _ in range(256):  # bounded: never starve the caller
            m = self._conn.recv_msg()
            if m is None:
                break
            out.append(m)
        return out

    def send_heartbeat(self) -> None:
        with self._lock:
            self._mav.heartbeat_send(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE)

    def send_actuators(self, target: tuple[int, int], messages: Sequence[ActuatorMessage]) -> None:
        system, component = target
        mav = self._mav
        with self._lock:
            if mav.signing.sign_outgoing or mav.send_callback is not None:
                self._send_actuators_pymavlink(system, component, messages)
                return
            for m in messages:
                if isinstance(m, ManualControlOut):
                    buf = manual_control_frame(mav.seq, mav.srcSystem, mav.srcComponent, system,
                                               m.x, m.y, m.z, m.r, 0, 0, m.extensions, m.s,
                                               m.t)  # fmt: skip
                else:
                    buf = rc_channels_override_frame(mav.seq, mav.srcSystem, mav.srcComponent,
                                                     system, component, m.channels)  # fmt: skip
                # what pymavlink's MAVLink.send does with the bytes it packs
                mav.file.write(buf)
                mav.seq = (mav.seq + 1) % 256
                mav.total_packets_sent += 1
                mav.total_bytes_sent += len(buf)

    def _send_actuators_pymavlink(self, system: int, component: int,
                                  messages: Sequence[ActuatorMessage]) -> None:  # fmt: skip
        """pymavlink's own encoder: signed links and send callbacks (the lock is held)."""
        for m in messages:
            if isinstance(m, ManualControlOut):
                self._mav.manual_control_send(system, m.x, m.y, m.z, m.r, 0, 0, m.extensions,
                                              m.s, m.t)  # fmt: skip
            else:
                self._mav.rc_channels_override_send(system, component, *m.channels)

    def send_command(self, target: tuple[int, int], command: int, params: Sequence[float],
                     confirmation: int) -> None:  # fmt: skip
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        with self._lock:
            self._mav.command_long_send(target[0], target[1], command, confirmation, *p[:7])

    def send_param_request(self, target: tuple[int, int], name: str) -> None:
        with self._lock:
            self._mav.param_request_read_send(target[0], target[1], name.encode(), -1)

    def close(self) -> None:
        with self._lock:
            self._conn.close()
