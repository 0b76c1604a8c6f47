"""mavlink-bridge: the real vehicle's stand-in on the Zenoh contract, over MAVLink to ArduSub.

A drop-in replacement for plant-service: it publishes ``{ns}/state`` (VehicleState) from the
autopilot's telemetry, realises each ``{ns}/wrench`` as thruster commands on the autopilot, and
declares ``{ns}/alive/bridge``; the controller cannot tell which of the two it talks to. Every
command it sends is also published on ``{ns}/thrusters`` (ThrusterCommand), and its link and
output state on ``{ns}/bridge/status`` (BridgeStatus).

The package is layered (pure parts first, transport last), one module per concern:

1. ``bridge.mappers`` (pure): wrench -> allocation -> ``pilot`` (``bridge.pilot_inverse``, the
   inverse of ArduSub's mixer ``bridge.ardusub`` and the T200 curve -> MANUAL_CONTROL, through
   ArduSub's joystick arithmetic ``bridge.joystick``) or ``thrusters`` (PWM per RC channel).
   Every outgoing value is checked against its limits before it can be sent.
2. ``bridge.telemetry`` (pure): ATTITUDE_QUATERNION + LOCAL_POSITION_NED (or ODOMETRY) ->
   VehicleState.
3. ``bridge.core``: ``BridgeCore`` (no I/O, time passed in), the link and output state machine.
4. ``bridge.link``: ``MavlinkLink``, the only code that touches pymavlink connections (the
   numbers it needs are ``bridge.mavlink_ids``).
5. This module: ``BridgeService``, Zenoh in and out, the threads, the start-up and shut-down
   sequences (after reading the vehicle back: ``bridge.vehicle_setup``).

Threads: the wrench thread (the newest wrench from a RingChannel(1): map, then send at once),
Zenoh's callback for the controller's token (neutral at once), the MAVLink receive thread
(heartbeats, telemetry -> state, COMMAND_ACKs), the output thread
(re-sends the last command at ``rate_hz``, detects timeouts and the lost link) and the
housekeeping thread (our GCS heartbeat, status). One lock guards the core; sends happen under it
so commands leave in the order they were decided.

Time: everything runs on the injected monotonic Clock (never wall-clock time for decisions).

One controller per namespace: only the wrenches of the source it follows are realised, by the
rules of :mod:`runtime.sources` (a source is live while its ``{ns}/alive/controller/<zid>``
token is there); another source's are refused, counted under ``foreign_wrench_source`` and
logged, and the summary names them (``wrench_sources``). Its own states carry its source id and
it declares ``{ns}/alive/bridge/<zid>`` next to ``{ns}/alive/bridge``.
"""

from __future__ import annotations

import json
import logging
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from bridge.config import (
    BridgeConfig,
    PositionSource,
)
from bridge.core import (
    BridgeCore,
    LinkState,
    Reason,
    Step,
    VehicleHeartbeat,
    heartbeat_of,
)
from bridge.link import (
    Link,
    LinkError,
    MavlinkLink,
)
from bridge.mappers import (
    PilotMapper,
    make_mapper,
)
from bridge.mavlink_ids import (
    MAV_AUTOPILOT_INVALID,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    MAV_CMD_REQUEST_MESSAGE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_IN_PROGRESS,
    MAV_RESULT_NAMES,
    MAV_TYPE_GCS,
    MSG_ID_ATTITUDE_QUATERNION,
    MSG_ID_AUTOPILOT_VERSION,
    MSG_ID_LOCAL_POSITION_NED,
    MSG_ID_ODOMETRY,
)
from bridge.telemetry import (
    TelemetryError,
    TelemetryFusion,
    attitude_of,
    local_position_of,
    odometry_of,
)
from bridge.vehicle_setup import (
    OPTIONAL_PARAMETERS,
    Preflight,
    assess,
    generation_of,
    parameters_to_read,
    version_text,
)
from interfaces.errors import EncodingError
from interfaces.keys import Keys, Role
from interfaces.messages import unpack_wrench
from runtime.clock import Clock, MonotonicClock
from runtime.sources import SourceFollower, sample_source, source_info

__all__ = [
    "BridgeService",
    "status_key",
]

log = logging.getLogger("mavlink-bridge")


def status_key(keys: Keys) -> str:
    """``{ns}/bridge/status``: where BridgeStatus goes (beside ``{ns}/thrusters``)."""
    return keys.bridge_status


@dataclass(slots=True)
class _Stats:
    latencies_ns: list[int] = field(default_factory=list)
    mapping_ns: list[int] = field(default_factory=list)
    """``mapper.command`` per wrench, in the wrench thread (after its wait for the wrench)."""
    send_errors: int = 0
    started_ns: int = 0

    def as_dict(self, core: BridgeCore, fusion: TelemetryFusion, now: int) -> dict[str, Any]:
        lat = np.array(self.latencies_ns, dtype=np.float64) / 1e3
        mapping = np.array(self.mapping_ns, dtype=np.float64) / 1e3

        def pct(p: float, a: npt.NDArray[np.float64] = lat) -> float | None:
            return float(np.percentile(a, p)) if a.size else None

        return {
            "states_published": core.states_published, "wrenches": core.wrenches,
            "commands_sent": core.commands_sent, "link_losses": core.link_losses,
            "send_errors": self.send_errors, "autopilot_reboots": fusion.reboots,
            "wrench_to_send_us_p50": pct(50), "wrench_to_send_us_p99": pct(99),
            "wrench_to_send_us_max": pct(100), "mapping_us_p50": pct(50, mapping),
            "mapping_us_p99": pct(99, mapping), "wall_time_s": (now - self.started_ns) / 1e9,
            "rejected_total": core.rejects.total,
            "rejected": dict(zip(*core.rejects.as_lists(), strict=True)),
        }  # fmt: skip


class _Throttle:
    """At most one log line per ``every_ns`` for one kind of repeated warning."""

    def __init__(self, every_ns: int = 1_000_000_000) -> None:
        self._every = every_ns
        self._next = 0
        self.suppressed = 0

    def ok(self, now: int) -> bool:
        if now >= self._next:
            self._next = now + self._every
            return True
        self.suppressed += 1
        return False


_MAX_LATENCIES: Final = 200_000


class BridgeService:
    """The bridge process's body: ``run(stop)`` connects, sets up, serves, shuts down.

    Args:
        config: the validated configuration.
        session: an open Zenoh session.
        clock: the monotonic clock (injected for tests).
        link: a Link (default: a MavlinkLink opened by ``run`` from ``config.mavlink``).
    """

    def __init__(self, config: BridgeConfig, session: Any, *, clock: Clock | None = None,
                 link: Link | None = None) -> None:  # fmt: skip
        import zenoh

        self.cfg = config
        self.clock: Clock = clock or MonotonicClock()
        self.mapper = make_mapper(config.vehicle, config.output)
        mv = config.mavlink
        self.core = BridgeCore(mapper=self.mapper, output=config.output,
                               heartbeat_timeout=mv.heartbeat_timeout, flight_mode=mv.flight_mode,
                               dry_run=config.dry_run,
                               require_mode=mv.set_mode and not config.dry_run,
                               require_position=True,
                               await_setup=mv.preflight)  # fmt: skip
        self.fusion = TelemetryFusion(config.telemetry)
        self.stats = _Stats(started_ns=self.clock.now_ns())
        self._lock = threading.Condition()
        self._acks: dict[int, int] = {}
        self._link = link
        self._target: tuple[int, int] = (config.mavlink.target_system,
                                         config.mavlink.target_component)  # fmt: skip
        self._armed_by_us = False
        self.preflight: Preflight | None = None
        self.check_only = False
        self._version: int | None = None
        self._params: dict[str, float] = {}
        self._position_said = False
        self._threads: list[threading.Thread] = []
        self._halt = threading.Event()  # stops the output and housekeeping threads
        self._wake = threading.Event()  # the output thread's deadline moved earlier
        self._rx_halt = threading.Event()
        self._warn = {k: _Throttle() for k in ("wrench", "telemetry", "send", "disarmed",
                                                "foreign")}  # fmt: skip
        self._session = session
        keys = config.keys
        reliable = {"congestion_control": zenoh.CongestionControl.BLOCK,
                    "reliability": zenoh.Reliability.RELIABLE}  # fmt: skip
        self._state_pub = session.declare_publisher(keys.state, express=True, **reliable)
        self._state_source = source_info(self._state_pub)
        self.sources = SourceFollower((Role.CONTROLLER,))
        self._thrusters_pub = session.declare_publisher(keys.thrusters, express=True, **reliable)
        self._status_pub = session.declare_publisher(status_key(keys), **reliable)
        liveliness = session.liveliness()
        # Newest wrench wins: if mapping ever falls behind the wrench rate, the ones it could not
        # get to are dropped instead of queued (latency stays one mapping, not a growing backlog).
        self._wrench_sub = session.declare_subscriber(keys.wrench, zenoh.handlers.RingChannel(1))
        self._subs = [
            liveliness.declare_subscriber(
                keys.alive(Role.CONTROLLER), self._on_controller, history=True
            ),
            liveliness.declare_subscriber(
                f"{keys.alive(Role.CONTROLLER)}/*", self._on_controller_source, history=True
            ),
        ]
        self._token: Any = None

    # --- Zenoh callbacks ---------------------------------------------------------------------
    def _wrench_loop(self) -> None:
        import zenoh

        handler = self._wrench_sub.handler
        while True:
            try:
                sample = handler.recv()
            except zenoh.ZError:
                return  # the subscriber was undeclared: shutting down
            self._on_wrench(sample)

    def _on_wrench(self, sample: Any) -> None:
        rx = self.clock.now_ns()
        source = sample_source(sample)
        if source != self.sources.followed:
            with self._lock:
                admitted = self.sources.admit(source)
                if not admitted.accepted:
                    self.core.rejects.add("foreign_wrench_source")
                    refused = self.sources.refused
            if not admitted.accepted:
                if refused == 1 or self._warn["foreign"].ok(rx):
                    log.warning("refused a wrench from a second source %s (following %s): %d "
                                "refused so far", source or "without source id",
                                self.sources.followed or "no source id", refused)  # fmt: skip
                return
            log.info("realising the wrenches of %s", source or "a source without id")
        try:
            stamp_ns, tau = unpack_wrench(sample.payload.to_bytes())
            t_map = self.clock.now_ns()
            cmd = self.mapper.command(np.array(tau))
            t_mapped = self.clock.now_ns()
        except (EncodingError, ValueError) as e:
            reason = e.reason if isinstance(e, EncodingError) else "bad_command"
            with self._lock:
                self.core.rejects.add(reason)
                total = self.core.rejects.total
            if self._warn["wrench"].ok(rx):
                log.warning("rejected wrench (%d rejected so far): %s", total, e)
            return
        with self._lock:
            step = self.core.on_wrench(stamp_ns, cmd, self.clock.now_ns())
            self._apply(step)
            if self.core.holding:
                self._wake.set()
        if step.send and len(self.stats.latencies_ns) < _MAX_LATENCIES:
            self.stats.latencies_ns.append(self.clock.now_ns() - rx)
            self.stats.mapping_ns.append(t_mapped - t_map)

    def _on_controller_source(self, sample: Any) -> None:
        import zenoh

        # no lock: a Zenoh thread a put under the lock may wait for (the follower queues it)
        self.sources.on_token(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

    def _on_controller(self, sample: Any) -> None:
        import zenoh

        alive = sample.kind == zenoh.SampleKind.PUT
        (log.info if alive else log.warning)("controller %s (%s)", "joined" if alive else "left",
                                             sample.key_expr)  # fmt: skip
        with self._lock:
            self._apply(self.core.on_controller(alive, self.clock.now_ns()))

    # --- MAVLink receive thread ----------------------------------------------------------------
    def _rx_loop(self, link: Link) -> None:
        handlers: dict[str, Callable[[Any, int], None]] = {
            "HEARTBEAT": self._on_heartbeat, "ATTITUDE_QUATERNION": self._on_attitude,
            "LOCAL_POSITION_NED": self._on_local_position, "ODOMETRY": self._on_odometry,
            "COMMAND_ACK": self._on_ack, "STATUSTEXT": self._on_statustext,
            "AUTOPILOT_VERSION": self._on_version, "PARAM_VALUE": self._on_param,
            "NAMED_VALUE_FLOAT": self._on_named_value,
        }  # fmt: skip
        while not self._rx_halt.is_set():
            try:
                msgs = link.receive(0.05)
            except (OSError, ValueError) as e:
                if self._warn["telemetry"].ok(self.clock.now_ns()):
                    log.warning("MAVLink receive failed: %s", e)
                self._rx_halt.wait(0.05)
                continue
            for m in msgs:
                handler = handlers.get(m.get_type())
                if handler is not None:
                    handler(m, self.clock.now_ns())

    def _from_vehicle(self, m: Any) -> bool:
        system, component = self._target
        return system != 0 and m.get_srcSystem() == system and m.get_srcComponent() == component

    def _on_heartbeat(self, m: Any, now: int) -> None:
        hb = heartbeat_of(m)
        if hb.mav_type == MAV_TYPE_GCS or hb.autopilot == MAV_AUTOPILOT_INVALID:
            return  # another GCS or a companion computer, not the autopilot
        with self._lock:
            system, component = self._target
            if hb.component != component or system not in (0, hb.system):
                return
            if system == 0:
                self._target = (hb.system, component)
            self._apply(self.core.on_heartbeat(hb, now))
            self._lock.notify_all()

    def _on_attitude(self, m: Any, now: int) -> None:
        if not self._from_vehicle(m):
            return
        try:
            st = self.fusion.on_attitude(attitude_of(m), now)
        except TelemetryError as e:
            self._telemetry_rejected(e, now)
            return
        if st is None:
            return
        with self._lock:
            if not self.core.publishing_states:
                return
            self.core.note_state(st.stamp_ns, now)
        self._state_pub.put(st.to_bytes(), source_info=self._state_source)

    def _on_local_position(self, m: Any, now: int) -> None:
        if self._from_vehicle(m):
            try:
                self.fusion.on_local_position(local_position_of(m), now)
            except TelemetryError as e:
                self._telemetry_rejected(e, now)
                return
            self._position(now)

    def _on_odometry(self, m: Any, now: int) -> None:
        if self._from_vehicle(m):
            try:
                self.fusion.on_odometry(odometry_of(m), now)
            except TelemetryError as e:
                self._telemetry_rejected(e, now)
                return
            self._position(now)

    def _position(self, now: int) -> None:
        with self._lock:
            self._apply(self.core.on_position(now))

    def _on_version(self, m: Any, now: int) -> None:
        if self._from_vehicle(m):
            with self._lock:
                self._version = int(m.flight_sw_version)
                self._lock.notify_all()

    def _on_param(self, m: Any, now: int) -> None:
        if not self._from_vehicle(m):
            return
        name = m.param_id if isinstance(m.param_id, str) else bytes(m.param_id).decode()
        value = float(m.param_value)
        if math.isfinite(value):
            with self._lock:
                self._params[name.rstrip("\x00")] = value
                self._lock.notify_all()

    def _on_named_value(self, m: Any, now: int) -> None:
        if not self._from_vehicle(m):
            return
        name = m.name if isinstance(m.name, str) else bytes(m.name).decode()
        if name.rstrip("\x00") != "PilotGain" or not math.isfinite(m.value):
            return
        mapper = self.mapper
        if isinstance(mapper, PilotMapper) and mapper.setup is not None and (
                abs(float(m.value) - mapper.gain) > 1e-6):  # fmt: skip
            new = mapper.with_gain(float(m.value))
            with self._lock:
                self.mapper = new
                self.core.set_mapper(new)
            log.info("vehicle joystick gain %.2f -> %.2f: MANUAL_CONTROL follows it",
                     mapper.gain, new.gain)  # fmt: skip

    def _telemetry_rejected(self, e: TelemetryError, now: int) -> None:
        with self._lock:
            self.core.rejects.add(e.reason)
        if self._warn["telemetry"].ok(now):
            log.warning("rejected telemetry: %s", e)

    def _on_ack(self, m: Any, now: int) -> None:
        if not self._from_vehicle(m):
            return
        target = getattr(m, "target_system", 0)
        if target not in (0, self.cfg.mavlink.system_id):
            return  # an answer to another GCS
        with self._lock:
            self._acks[int(m.command)] = int(m.result)
            self._lock.notify_all()

    def _on_statustext(self, m: Any, now: int) -> None:
        if self._from_vehicle(m):
            text = m.text if isinstance(m.text, str) else bytes(m.text).decode(errors="replace")
            log.info("vehicle says: %s", text.rstrip("\x00"))

    # --- output and housekeeping threads ---------------------------------------------------------
    def _apply(self, step: Step) -> None:
        """Carry out a core Step; the caller holds the lock."""
        if step.send and self._link is not None:
            try:
                self._link.send_actuators(self._target, step.send)
            except OSError as e:
                self.stats.send_errors += 1
                if self._warn["send"].ok(self.clock.now_ns()):
                    log.error("sending to the vehicle failed: %s", e)
        record = step.publish  # built now, after the send
        if record is not None:
            self._thrusters_pub.put(record.to_bytes())
        if step.status_changed:
            self._status_pub.put(self.core.status(self.clock.now_ns()).to_bytes())

    def _output_loop(self) -> None:
        while not self._halt.is_set():
            now = self.clock.now_ns()
            with self._lock:
                self._apply(self.core.tick(now))
                deadline = self.core.deadline(now)
            self.clock.sleep_until(deadline, self._wake)
            self._wake.clear()

    def _housekeeping_loop(self) -> None:
        hb_period = int(1e9 / self.cfg.mavlink.heartbeat_rate_hz)
        status_period = int(1e9 / self.cfg.status_rate_hz)
        now = self.clock.now_ns()
        next_hb = next_status = now
        while not self._halt.is_set():
            now = self.clock.now_ns()
            if now >= next_hb and self._link is not None:
                try:
                    self._link.send_heartbeat()
                except OSError as e:
                    if self._warn["send"].ok(now):
                        log.error("sending our heartbeat failed: %s", e)
                next_hb += hb_period
            if now >= next_status:
                with self._lock:
                    status = self.core.status(now)
                    hb = self.core.vehicle
                    running = self.core.ready and not self.cfg.dry_run
                self._status_pub.put(status.to_bytes())
                if running and hb is not None and not hb.armed and self._warn["disarmed"].ok(now):
                    log.warning("the vehicle is disarmed: commands have no effect until armed")
                next_status += status_period
            if self.clock.sleep_until(min(next_hb, next_status), self._halt):
                return

    def _start(self, target: Callable[[], None], name: str) -> None:
        t = threading.Thread(target=target, name=name, daemon=True)
        t.start()
        self._threads.append(t)

    # --- start-up ---------------------------------------------------------------------------------
    def _wait(self, pred: Callable[[], bool], timeout: float | None, stop: threading.Event) -> bool:
        """Wait (lock held by the caller's ``with``) until ``pred()``; False on timeout or stop."""
        deadline = None if timeout is None else self.clock.now_ns() + int(timeout * 1e9)
        while not pred():
            if stop.is_set():
                return False
            left = 0.1 if deadline is None else (deadline - self.clock.now_ns()) / 1e9
            if left <= 0:
                return False
            self._lock.wait(min(left, 0.1))
        return True

    def _command(self, command: int, params: Sequence[float], what: str,
                 stop: threading.Event) -> int | None:  # fmt: skip
        """Send a COMMAND_LONG until its COMMAND_ACK arrives; the result, or None (no answer)."""
        mv = self.cfg.mavlink
        assert self._link is not None
        for attempt in range(mv.command_retries):
            with self._lock:
                self._acks.pop(command, None)
                target = self._target
            self._link.send_command(target, command, params, attempt)
            with self._lock:
                got = self._wait(lambda: command in self._acks, mv.command_timeout, stop)
                result = self._acks.pop(command, None) if got else None
                if result == MAV_RESULT_IN_PROGRESS:  # the final answer follows
                    got = self._wait(lambda: command in self._acks, mv.command_timeout * 5, stop)
                    result = self._acks.pop(command, None) if got else None
            if result is not None:
                return result
            if stop.is_set():
                return None
            log.warning("%s: no COMMAND_ACK within %.1f s (attempt %d of %d)", what,
                        mv.command_timeout, attempt + 1, mv.command_retries)  # fmt: skip
        return None

    def _verify(self, pred: Callable[[VehicleHeartbeat], bool], stop: threading.Event) -> bool:
        """Wait for a heartbeat satisfying ``pred`` (a few heartbeat periods)."""
        timeout = max(3.0, 3.0 / self.cfg.mavlink.heartbeat_rate_hz)
        with self._lock:
            return self._wait(lambda: self.core.vehicle is not None and pred(self.core.vehicle),
                              timeout, stop)  # fmt: skip

    def _set_mode(self, stop: threading.Event) -> bool:
        mode = self.cfg.mavlink.flight_mode
        with self._lock:
            hb = self.core.vehicle
        if hb is not None and hb.custom_mode == mode:
            log.info("vehicle already in flight mode %d", mode)
            return True
        if not self.cfg.mavlink.set_mode:
            log.warning("vehicle in flight mode %s, not %d (set_mode = false: left as is)",
                        hb.custom_mode if hb else "?", mode)  # fmt: skip
            return True
        result = self._command(MAV_CMD_DO_SET_MODE, [MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode],
                               f"set flight mode {mode}", stop)  # fmt: skip
        if result != MAV_RESULT_ACCEPTED:
            log.error("set flight mode %d: %s", mode, _result_text(result))
            return False
        if not self._verify(lambda h: h.custom_mode == mode, stop):
            log.error("set flight mode %d: accepted, but the heartbeat does not show it", mode)
            return False
        log.info("flight mode %d set and verified", mode)
        return True

    def _arm(self, arm: bool, stop: threading.Event) -> bool:
        what = "arm" if arm else "disarm"
        with self._lock:
            hb = self.core.vehicle
        if hb is not None and hb.armed == arm:
            log.info("vehicle already %sed", what)
            return True
        result = self._command(MAV_CMD_COMPONENT_ARM_DISARM, [1.0 if arm else 0.0], what, stop)
        if result != MAV_RESULT_ACCEPTED:
            log.error("%s: %s", what, _result_text(result))
            return False
        if not self._verify(lambda h: h.armed == arm, stop):
            log.error("%s: accepted, but the heartbeat does not show it", what)
            return False
        log.info("vehicle %sed (verified from its heartbeat)", what)
        return True

    def _request_rates(self, stop: threading.Event) -> None:
        tm = self.cfg.telemetry
        if tm.request_rate_hz <= 0:
            return
        ids = {"ATTITUDE_QUATERNION": MSG_ID_ATTITUDE_QUATERNION,
               "LOCAL_POSITION_NED": MSG_ID_LOCAL_POSITION_NED}  # fmt: skip
        if tm.position_source is not PositionSource.LOCAL_POSITION_NED:
            ids["ODOMETRY"] = MSG_ID_ODOMETRY
        interval_us = 1e6 / tm.request_rate_hz
        for name, msg_id in ids.items():
            result = self._command(MAV_CMD_SET_MESSAGE_INTERVAL, [msg_id, interval_us],
                                   f"stream {name} at {tm.request_rate_hz:g} Hz", stop)  # fmt: skip
            if result == MAV_RESULT_ACCEPTED:
                log.info("%s requested at %g Hz", name, tm.request_rate_hz)
            elif msg_id != MSG_ID_ODOMETRY or tm.position_source is PositionSource.ODOMETRY:
                log.warning("%s at %g Hz: %s (telemetry may come slower)", name,
                            tm.request_rate_hz, _result_text(result))  # fmt: skip

    def _setup(self, stop: threading.Event) -> int:
        mv = self.cfg.mavlink
        log.info("waiting for the vehicle's heartbeat on %s", mv.connection)
        with self._lock:
            found = self._wait(lambda: self.core.link is LinkState.UP,
                               mv.connect_timeout or None, stop)  # fmt: skip
        if not found:
            if stop.is_set():
                return 0
            log.error("no vehicle heartbeat on %s within %.0f s", mv.connection, mv.connect_timeout)
            return 1
        code = self._run_preflight(stop)
        if code is not None:
            return code
        self._request_rates(stop)
        if self.cfg.dry_run:
            log.info("dry run: flight mode and arming left as they are; nothing will be sent")
        else:
            if not self._set_mode(stop):
                return 1
            if self.cfg.arm:
                if not self._arm(True, stop):
                    return 1
                self._armed_by_us = True
        with self._lock:
            self._apply(self.core.set_ready(self.clock.now_ns()))
            if self.core.reason is Reason.NO_POSITION and not self._position_said:
                self._position_said = True
                log.warning("no position from the vehicle (LOCAL_POSITION_NED or ODOMETRY): "
                            "ArduSub sends it only when its EKF has a position (a DVL or other "
                            "positioning, and an origin set). No state is published and the "
                            "outputs stay neutral until it comes")  # fmt: skip
        keys = self.cfg.keys
        self._source_token = self._session.liveliness().declare_token(
            keys.alive_source(Role.BRIDGE, self._session.zid())
        )
        self._token = self._session.liveliness().declare_token(keys.alive(Role.BRIDGE))
        log.info("ready: %s output at %g Hz, wrench timeout %g s%s", self.cfg.output.mode.value,
                 self.cfg.output.rate_hz, self.cfg.output.wrench_timeout,
                 " (dry run)" if self.cfg.dry_run else "")  # fmt: skip
        return 0

    def _read_vehicle(self, stop: threading.Event) -> tuple[int | None, dict[str, float]]:
        """AUTOPILOT_VERSION and the parameters the mapping depends on (PARAM_REQUEST_READ, the
        missing ones asked again up to ``command_retries`` times)."""
        mv = self.cfg.mavlink
        for command, params in ((MAV_CMD_REQUEST_MESSAGE, [MSG_ID_AUTOPILOT_VERSION]),
                                (MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, [1.0])):  # fmt: skip
            result = self._command(command, params, "request AUTOPILOT_VERSION", stop)
            with self._lock:
                if result == MAV_RESULT_ACCEPTED and self._wait(
                        lambda: self._version is not None, mv.command_timeout, stop):  # fmt: skip
                    break
        with self._lock:
            version = self._version
        gen = generation_of(version_text(version)) if version is not None else "4.6"
        names = parameters_to_read(gen, self.mapper.n_thrusters)
        needed = [k for k in names if k not in OPTIONAL_PARAMETERS]
        assert self._link is not None
        for attempt in range(mv.command_retries):
            with self._lock:
                # a name this firmware lacks is never answered: those are asked once
                missing = [k for k in (names if attempt == 0 else needed) if k not in self._params]
                target = self._target
            if not missing:
                break
            for k in missing:
                self._link.send_param_request(target, k)
            with self._lock:
                self._wait(lambda: all(k in self._params for k in needed), mv.command_timeout, stop)
        with self._lock:
            return version, dict(self._params)

    def _run_preflight(self, stop: threading.Event) -> int | None:
        """Read the vehicle back and build the mapping from it; an exit code to stop with, or
        None to go on."""
        if not self.cfg.mavlink.preflight:
            log.warning("preflight off (mavlink.preflight = false): the mapping assumes the "
                        "vehicle is set up as the README says")  # fmt: skip
            return 0 if self.check_only else None
        version, params = self._read_vehicle(stop)
        if stop.is_set():
            return 0
        pre = assess(version, params, self.cfg)
        self.preflight = pre
        for line in pre.report().splitlines():
            (log.info if pre.ok or "REFUSED" not in line else log.error)("%s", line)
        if self.check_only:
            print(pre.report(), flush=True)
            return 0 if pre.ok else 1
        if not pre.ok:
            if self.cfg.dry_run:
                log.error("dry run goes on with the assumed mapping; the vehicle would be refused")
                return None
            log.error("refusing to drive this vehicle: the model cannot represent it (above)")
            return 1
        assert pre.setup is not None
        mapper = make_mapper(self.cfg.vehicle, self.cfg.output, pre.setup)
        with self._lock:
            self.mapper = mapper
            self.core.set_mapper(mapper)
        return None

    def _shutdown(self) -> int:
        """Neutral, then disarm if we armed; returns the exit code."""
        with self._lock:
            step = self.core.shutdown(self.clock.now_ns())
            self._apply(step)
        if step.send:
            self._halt.wait(1.0 / self.cfg.output.rate_hz)
            with self._lock:
                if self.core.link is LinkState.UP:  # again, in case a datagram was lost
                    self._apply(Step(send=step.send))
        self._halt.set()
        self._wake.set()
        code = 0
        if self._armed_by_us:
            with self._lock:
                up = self.core.link is LinkState.UP
            if not up:
                log.error("cannot disarm: the MAVLink link is down (the vehicle's pilot-input "
                          "failsafe disarms it)")  # fmt: skip
                code = 1
            elif not self._arm(False, threading.Event()):
                log.error("disarm failed: disarm the vehicle by hand")
                code = 1
        return code

    def run(self, stop: threading.Event) -> int:
        """Connect, set up, serve until ``stop``, shut down. Returns the exit code.

        0: clean stop (SIGINT/SIGTERM); 1: no vehicle, a command refused, or disarm failed.
        """
        if self._link is None:
            try:
                self._link = MavlinkLink(self.cfg.mavlink, clock=self.clock)
            except LinkError as e:
                log.error("%s", e)
                return 1
        link = self._link
        t_rx = threading.Thread(target=self._rx_loop, args=(link,), name="mavlink-rx", daemon=True)
        t_rx.start()
        t_wrench = threading.Thread(target=self._wrench_loop, name="wrench", daemon=True)
        t_wrench.start()
        self._start(self._housekeeping_loop, "housekeeping")
        self._start(self._output_loop, "output")
        try:
            code = self._setup(stop)
            if code == 0 and not stop.is_set() and not self.check_only:
                stop.wait()
            code = max(code, self._shutdown())
        finally:
            self._wrench_sub.undeclare()
            t_wrench.join(5.0)
            self._halt.set()
            self._wake.set()
            for t in self._threads:
                t.join(5.0)
            with self._lock:
                self._status_pub.put(self.core.status(self.clock.now_ns()).to_bytes())
            self._rx_halt.set()
            t_rx.join(5.0)
            if self._token is not None:
                self._token.undeclare()
            link.close()
        log.info("bridge done: %d states, %d wrenches, %d commands sent, %d rejected",
                 self.core.states_published, self.core.wrenches, self.core.commands_sent,
                 self.core.rejects.total)  # fmt: skip
        return code

    def summary(self) -> dict[str, Any]:
        with self._lock:
            out = self.stats.as_dict(self.core, self.fusion, self.clock.now_ns())
            out["wrench_sources"] = self.sources.summary()
            return out

    def write_summary(self, path: str | Path) -> None:
        """Write the run's figures as JSON."""
        Path(path).write_text(json.dumps(self.summary(), indent=2))


def _result_text(result: int | None) -> str:
    if result is None:
        return "no COMMAND_ACK"
    return f"refused with MAV_RESULT_{MAV_RESULT_NAMES.get(result, str(result))}"
