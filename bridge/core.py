"""``BridgeCore`` (no I/O, time passed in): the link and output state machine.

Output is neutral when the controller's liveliness token is gone or no wrench came for
``wrench_timeout``; nothing is sent while no vehicle heartbeat came for ``heartbeat_timeout``."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Final

from bridge.config import (
    OutputSettings,
)
from bridge.mappers import (
    ActuatorCommand,
    ActuatorMessage,
    Mapper,
)
from bridge.mavlink_ids import (
    MAV_MODE_FLAG_SAFETY_ARMED,
)
from interfaces.errors import RejectCounter
from interfaces.messages import BridgeStatus, ThrusterCommand

__all__ = [
    "BridgeCore",
    "LinkState",
    "OutputState",
    "Reason",
    "Step",
    "VehicleHeartbeat",
    "heartbeat_of",
]

log = logging.getLogger("mavlink-bridge")


class LinkState(StrEnum):
    WAITING = "waiting"
    UP = "up"
    LOST = "lost"


class OutputState(StrEnum):
    ACTIVE = "active"
    NEUTRAL = "neutral"
    STOPPED = "stopped"


class Reason(StrEnum):
    """Why the output is neutral or stopped (BridgeStatus.reason)."""

    NONE = ""
    STARTING = "starting"
    NO_CONTROLLER = "no_controller"
    CONTROLLER_GONE = "controller_gone"
    NO_WRENCH = "no_wrench"
    WRENCH_TIMEOUT = "wrench_timeout"
    WRONG_MODE = "wrong_mode"
    NO_POSITION = "no_position"
    """The vehicle sends no position (LOCAL_POSITION_NED or ODOMETRY): no state to publish."""
    NO_LINK = "no_link"
    LINK_LOST = "link_lost"
    SHUTDOWN = "shutdown"


@dataclass(frozen=True, slots=True)
class VehicleHeartbeat:
    """The fields of the vehicle's HEARTBEAT the bridge uses."""

    system: int
    component: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)


def heartbeat_of(m: Any) -> VehicleHeartbeat:
    """VehicleHeartbeat from a pymavlink HEARTBEAT."""
    return VehicleHeartbeat(system=int(m.get_srcSystem()), component=int(m.get_srcComponent()),
                            mav_type=int(m.type), autopilot=int(m.autopilot),
                            base_mode=int(m.base_mode), custom_mode=int(m.custom_mode),
                            system_status=int(m.system_status))  # fmt: skip


@dataclass(frozen=True, slots=True)
class Step:
    """What to do after one core event: messages to send now, a record to publish, status.

    The record (``publish``) is built from ``recorded`` when read, so that the service sends
    the messages before it spends time on the record.
    """

    send: tuple[ActuatorMessage, ...] = ()
    recorded: ActuatorCommand | None = None
    """The command to record (None: nothing to publish), stamped ``record_stamp_ns``."""
    record_stamp_ns: int = 0
    dry_run: bool = False
    status_changed: bool = False

    @property
    def publish(self) -> ThrusterCommand | None:
        """The ThrusterCommand to publish, or None."""
        if self.recorded is None:
            return None
        return self.recorded.thruster_command(self.record_stamp_ns, dry_run=self.dry_run)


_NOTHING: Final = Step()


class BridgeCore:
    """The bridge's decisions, as a function of events and the time they happen (ns).

    Output, highest rule first: shutting down -> stopped; no vehicle heartbeat yet or none for
    ``heartbeat_timeout`` -> stopped (nothing is sent); the vehicle not read back yet
    (``await_setup``) -> stopped; set-up not done -> neutral; the vehicle
    left the flight mode the bridge set (``require_mode``) -> neutral; no position fix for 1 s
    (``require_position``: no state to publish, so none to answer) -> neutral; controller's token
    absent -> neutral (and the cached wrench is dropped); no wrench yet, or none for
    ``wrench_timeout`` -> neutral; else active. Entering neutral sends neutral at once; the
    current command is re-sent whenever ``1 / rate_hz`` passed without a send (1.5 / rate_hz
    after a wrench's own send: wrenches at the stream's rate make the stream, a late one is
    covered by a re-send, and the two do not both go out each period). Wrenches go out at least
    half a period apart: one that comes sooner after the last wrench sent (a stream bunched by a
    starved process on the way) is held and goes out when the half period is up, a newer one
    replacing it, so the vehicle never gets wrenches at more than twice ``rate_hz``. A dry run
    decides the same but sends nothing. Not thread-safe: the service holds a lock around every call.
    """

    def __init__(self, *, mapper: Mapper, output: OutputSettings, heartbeat_timeout: float,
                 flight_mode: int, dry_run: bool, require_mode: bool = False,
                 require_position: bool = False, await_setup: bool = False) -> None:  # fmt: skip
        self._neutral = mapper.neutral()
        self.require_position = require_position
        self._set_up = not await_setup
        self._period_ns = round(1e9 / output.rate_hz)
        self._timeout_ns = round(output.wrench_timeout * 1e9)
        self._hb_timeout_ns = round(heartbeat_timeout * 1e9)
        self.flight_mode = flight_mode
        self.require_mode = require_mode
        self.dry_run = dry_run
        self.rejects = RejectCounter()
        self.link = LinkState.WAITING
        self.vehicle: VehicleHeartbeat | None = None
        self.ready = False
        self.controller_alive = False
        self._controller_seen = False
        self._shutdown = False
        self._hb_ns: int | None = None
        self._cmd: ActuatorCommand | None = None
        self._cmd_stamp = -1
        self._rx_ns: int | None = None
        self._last_send_ns: int | None = None
        self._resend_ns = self._period_ns  # re-send after this long without a send
        self._min_gap_ns = self._period_ns // 2
        self._wrench_sent_ns: int | None = None
        self._held: tuple[ActuatorCommand, int] | None = None  # a wrench held by the gap
        self._state_stamp_ns = 0
        self._state_pub_ns: int | None = None
        self.output, self.reason = OutputState.STOPPED, Reason.NO_LINK
        self._pos_ns: int | None = None
        self._pos_timeout_ns = 1_000_000_000
        self.commands_sent = 0
        self.wrenches = 0
        self.states_published = 0
        self.link_losses = 0

    # --- events --------------------------------------------------------------------------
    def on_heartbeat(self, hb: VehicleHeartbeat, now: int) -> Step:
        """A heartbeat of the vehicle: the link is up (again); armed and mode tracked."""
        prev = self.vehicle
        self.vehicle = hb
        self._hb_ns = now
        changed = False
        if self.link is not LinkState.UP:
            log.info("vehicle heartbeat: system %d component %d, type %d, autopilot %d, "
                     "%s, mode %d%s", hb.system, hb.component, hb.mav_type, hb.autopilot,
                     "armed" if hb.armed else "disarmed", hb.custom_mode,
                     " (link restored)" if self.link is LinkState.LOST else "")  # fmt: skip
            self.link = LinkState.UP
            changed = True
        elif prev is not None:
            if prev.armed != hb.armed:
                (log.info if hb.armed else log.warning)("vehicle %s", "armed" if hb.armed
                                                        else "disarmed")  # fmt: skip
                changed = True
            if prev.custom_mode != hb.custom_mode:
                level = logging.INFO if hb.custom_mode == self.flight_mode else logging.WARNING
                log.log(level, "vehicle flight mode %d -> %d", prev.custom_mode, hb.custom_mode)
                changed = True
        return self._evaluate(now, changed)

    def on_wrench(self, stamp_ns: int, cmd: ActuatorCommand, now: int) -> Step:
        """A decoded, mapped wrench: realise it at once when the output is active.

        Dropped (counted): a wrench older than the last one (``stale_wrench``), and once states
        are published, one that answers an old state (``wrench_for_old_state``): its stamp is
        more than ``wrench_timeout`` behind the newest state's, or it is not newer than that
        state and no state went out for ``wrench_timeout`` (wrenches that waited in a buffer
        while this process was stopped or starved must not drive the vehicle).
        """
        if stamp_ns < self._cmd_stamp:
            self.rejects.add("stale_wrench")
            return _NOTHING
        if self._state_pub_ns is not None and (
            stamp_ns < self._state_stamp_ns - self._timeout_ns
            or (stamp_ns <= self._state_stamp_ns and now - self._state_pub_ns > self._timeout_ns)
        ):
            self.rejects.add("wrench_for_old_state")
            return _NOTHING
        self.wrenches += 1
        if not self.controller_alive:
            self.rejects.add("no_controller_token")  # not from a live controller: ignored
            return self._evaluate(now, False)
        self._cmd, self._cmd_stamp, self._rx_ns = cmd, stamp_ns, now
        out, reason = self._decide(now)
        changed = self._transition(out, reason, now)
        if out is OutputState.ACTIVE:
            if self._wrench_sent_ns is not None and now - self._wrench_sent_ns < self._min_gap_ns:
                self._held = (cmd, stamp_ns)
                return Step(status_changed=changed)
            self._wrench_sent_ns = now
            step = self._send(cmd, now, record=(cmd, stamp_ns), changed=changed)
            # the next wrench is due one period on: re-send only if it is half a period late
            # (not twice per period, the re-send racing the wrench)
            self._resend_ns = self._period_ns + self._period_ns // 2
            return step
        return Step(status_changed=changed)

    def on_controller(self, alive: bool, now: int) -> Step:
        """The controller's liveliness token appeared (True) or disappeared (False)."""
        self.controller_alive = alive
        if alive:
            self._controller_seen = True
        else:
            self._cmd, self._rx_ns = None, None
        return self._evaluate(now, False)

    def on_position(self, now: int) -> Step:
        """A position fix (LOCAL_POSITION_NED or ODOMETRY) arrived."""
        had = self._has_position(now)
        self._pos_ns = now
        return self._evaluate(now, not had)

    def set_mapper(self, mapper: Mapper) -> None:
        """Map with ``mapper`` from now on (the vehicle read back, or its gain changed); with
        ``await_setup``, nothing is sent before the first call (or ``set_ready``)."""
        self._neutral = mapper.neutral()
        self._set_up = True

    def _has_position(self, now: int) -> bool:
        return self._pos_ns is not None and now - self._pos_ns <= self._pos_timeout_ns

    def set_ready(self, now: int) -> Step:
        """Set-up done (mode set, armed if asked): wrenches may now be realised."""
        self.ready = True
        self._set_up = True
        return self._evaluate(now, True)

    def shutdown(self, now: int) -> Step:
        """Stop: neutral once (unless nothing may be sent), then nothing more."""
        was = self.output
        self._shutdown = True
        self._transition(OutputState.STOPPED, Reason.SHUTDOWN, now)
        if was is OutputState.STOPPED:
            return Step(status_changed=True)
        return self._send(self._neutral, now, record=self._neutral_record(), changed=True)

    def tick(self, now: int) -> Step:
        """Periodic: timeouts, the lost link, and re-sending at ``rate_hz``."""
        return self._evaluate(now, False)

    def note_state(self, stamp_ns: int, now: int) -> None:
        """A state was published at ``now`` (neutral records carry its stamp; wrenches answering
        much older ones are dropped, see ``on_wrench``)."""
        self._state_stamp_ns = stamp_ns
        self._state_pub_ns = now
        self.states_published += 1

    @property
    def holding(self) -> bool:
        """A wrench waits for the half period since the last one sent (``deadline`` says when)."""
        return self._held is not None

    @property
    def publishing_states(self) -> bool:
        """States go out once set-up is done and while the link is up."""
        return self.ready and self.link is LinkState.UP and not self._shutdown

    def deadline(self, now: int) -> int:
        """When ``tick`` must run next, ns."""
        t = now + self._period_ns
        if self.output is not OutputState.STOPPED and self._last_send_ns is not None:
            t = min(t, self._last_send_ns + self._resend_ns)
            if self._held is not None and self._wrench_sent_ns is not None:
                t = min(t, self._wrench_sent_ns + self._min_gap_ns)
        if self.output is OutputState.ACTIVE and self._rx_ns is not None:
            t = min(t, self._rx_ns + self._timeout_ns + 1)
        if self.link is LinkState.UP and self._hb_ns is not None:
            t = min(t, self._hb_ns + self._hb_timeout_ns + 1)
        if self._pos_ns is not None and self._has_position(now):
            t = min(t, self._pos_ns + self._pos_timeout_ns + 1)
        return max(t, now)

    def status(self, now: int) -> BridgeStatus:
        hb = self.vehicle
        reasons, counts = self.rejects.as_lists()
        return BridgeStatus(
            stamp_ns=now, link=self.link.value, output=self.output.value, reason=self.reason.value,
            vehicle_system=hb.system if hb else 0, armed=hb.armed if hb else False,
            custom_mode=hb.custom_mode if hb else 0,
            mode_ok=hb is not None and hb.custom_mode == self.flight_mode, dry_run=self.dry_run,
            heartbeat_age=(now - self._hb_ns) / 1e9 if self._hb_ns is not None else -1.0,
            wrench_age=(now - self._rx_ns) / 1e9 if self._rx_ns is not None else -1.0,
            commands_sent=self.commands_sent, states_published=self.states_published,
            rejected_total=self.rejects.total, reject_reasons=tuple(reasons),
            reject_counts=tuple(counts),
        )  # fmt: skip

    # --- internals -------------------------------------------------------------------------
    def _decide(self, now: int) -> tuple[OutputState, Reason]:
        if self._shutdown:
            return OutputState.STOPPED, Reason.SHUTDOWN
        if self.link is LinkState.WAITING:
            return OutputState.STOPPED, Reason.NO_LINK
        if self.link is LinkState.LOST:
            return OutputState.STOPPED, Reason.LINK_LOST
        if not self._set_up:
            return OutputState.STOPPED, Reason.STARTING  # even neutral depends on the set-up
        if not self.ready:
            return OutputState.NEUTRAL, Reason.STARTING
        if self.require_mode and self.vehicle is not None and (
                self.vehicle.custom_mode != self.flight_mode):  # fmt: skip
            return OutputState.NEUTRAL, Reason.WRONG_MODE  # the inputs would mean something else
        if self.require_position and not self._has_position(now):
            return OutputState.NEUTRAL, Reason.NO_POSITION  # no state: nothing to answer
        if not self.controller_alive:
            return OutputState.NEUTRAL, (Reason.CONTROLLER_GONE if self._controller_seen
                                         else Reason.NO_CONTROLLER)  # fmt: skip
        if self._cmd is None or self._rx_ns is None:
            return OutputState.NEUTRAL, Reason.NO_WRENCH
        if now - self._rx_ns > self._timeout_ns:
            return OutputState.NEUTRAL, Reason.WRENCH_TIMEOUT
        return OutputState.ACTIVE, Reason.NONE

    def _check_link(self, now: int) -> bool:
        if (self.link is LinkState.UP and self._hb_ns is not None
                and now - self._hb_ns > self._hb_timeout_ns):  # fmt: skip
            self.link = LinkState.LOST
            self.link_losses += 1
            log.error("MAVLink heartbeat lost: none for %.1f s; stopped sending to the vehicle",
                      (now - self._hb_ns) / 1e9)  # fmt: skip
            return True
        return False

    def _transition(self, out: OutputState, reason: Reason, now: int) -> bool:
        if (out, reason) == (self.output, self.reason):
            return False
        detail = ""
        if reason is Reason.WRENCH_TIMEOUT and self._rx_ns is not None:
            detail = f" (no wrench for {(now - self._rx_ns) / 1e6:.0f} ms)"
        level = logging.INFO if out is OutputState.ACTIVE or reason in (
            Reason.STARTING, Reason.NO_CONTROLLER, Reason.NO_WRENCH, Reason.SHUTDOWN,
            Reason.NO_LINK) else logging.WARNING  # fmt: skip
        log.log(level, "output %s%s%s", out.value, f": {reason.value}" if reason.value else "",
                detail)  # fmt: skip
        self.output, self.reason = out, reason
        return True

    def _evaluate(self, now: int, changed: bool) -> Step:
        changed = self._check_link(now) or changed
        was = self.output
        out, reason = self._decide(now)
        changed = self._transition(out, reason, now) or changed
        if out is not OutputState.ACTIVE:
            self._held, self._wrench_sent_ns = None, None  # a stream anew when active again
        if out is OutputState.STOPPED:
            return Step(status_changed=changed)
        if out is OutputState.NEUTRAL:
            if was is not OutputState.NEUTRAL:  # entering neutral: at once, and recorded
                return self._send(self._neutral, now, record=self._neutral_record(),
                                  changed=changed)  # fmt: skip
            cmd = self._neutral
        else:
            assert self._cmd is not None
            cmd = self._cmd
            held = self._held
            if held is not None and now - (self._wrench_sent_ns or 0) >= self._min_gap_ns:
                self._held, self._wrench_sent_ns = None, now
                step = self._send(cmd, now, record=held, changed=changed)
                self._resend_ns = self._period_ns + self._period_ns // 2
                return step
        if self._last_send_ns is None or now - self._last_send_ns >= self._resend_ns:
            return self._send(cmd, now, record=None, changed=changed)
        return Step(status_changed=changed)

    def _neutral_record(self) -> tuple[ActuatorCommand, int]:
        return self._neutral, self._state_stamp_ns

    def _send(self, cmd: ActuatorCommand, now: int, *, record: tuple[ActuatorCommand, int] | None,
              changed: bool) -> Step:  # fmt: skip
        """Send ``cmd`` (unless a dry run) and record ``record`` (a command and its stamp)."""
        self._last_send_ns = now
        self._resend_ns = self._period_ns
        recorded, stamp = record if record is not None else (None, 0)
        if self.dry_run:
            return Step(recorded=recorded, record_stamp_ns=stamp, dry_run=True,
                        status_changed=changed)  # fmt: skip
        self.commands_sent += 1
        return Step(send=cmd.messages, recorded=recorded, record_stamp_ns=stamp, dry_run=False,
                    status_changed=changed)  # fmt: skip
