"""dp-service: the controller on the Zenoh contract, a thin shell over ``ControllerLoop``.

It answers each ``{ns}/state`` with one ``{ns}/wrench`` stamped with that state's stamp and
publishes ``{ns}/controller/status``. ``{ns}/setpoint`` sets the pose to hold.
``{ns}/controller/reset`` (a put, or a query that gets a reply) zeroes the adaptive estimates. So
does ``{ns}/bridge/status`` when the bridge drives the vehicle again after it was disarmed,
neutral or stopped (``ControllerLoop.on_bridge_status``). Those inputs take effect at the next
state, and each is published on ``{ns}/controller/input`` as it does (``DpService``).

One plant per namespace: it follows one source of ``{ns}/state`` by the rules of
:mod:`runtime.sources`. A source is live while its ``{ns}/alive/plant/<zid>`` or
``{ns}/alive/bridge/<zid>`` token is there. The first state's source is followed (if it is live,
or if no source is live at all); another source's states are refused, counted under
``foreign_state_source`` in the status' reject counts and logged (its first state, then at most
one line per 10 s); the controller moves to another source only once the followed one has no
token and the other one has. Its own wrenches carry its source id, and it declares
``{ns}/alive/controller/<zid>`` next to ``{ns}/alive/controller``, so the vehicle side can do the
same. Whether the followed source is live goes to the loop (``on_source_liveliness``): a new
timeline of its states is followed only while it is.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from dp_service.controller import ControllerConfig
from dp_service.loop import ControllerLoop, LoopSettings
from interfaces.errors import EncodingError
from interfaces.keys import Keys, Role
from interfaces.messages import (
    BridgeStatus,
    ControllerInput,
    ControllerStatus,
    Message,
    Setpoint,
    VehicleState,
    Wrench,
)
from interfaces.ros2 import TYPE_HASHES
from runtime.ros2_node import Ros2Node
from runtime.sources import SourceFollower, sample_source, source_info, token_zid
from runtime.throttle import ThrottledLog

__all__ = ["DpService", "DpServiceConfig"]

log = logging.getLogger("dp-service")

RESET_PAYLOADS = (b"", b"reset")
"""What a put on ``{ns}/controller/reset`` may carry; anything else is rejected and counted."""


@dataclass(frozen=True, slots=True)
class DpServiceConfig:
    """Everything dp-service needs: the controller, the loop settings, keys, status rate."""

    controller: ControllerConfig
    loop: LoopSettings = field(default_factory=LoopSettings)
    keys: Keys = field(default_factory=Keys)
    status_every: int = 1
    ros2_domain: int | None = None
    """Also a ROS 2 node on rmw_zenoh in this domain (interfaces.ros2); None: not."""


INPUT_QUEUE: Final = 8
"""Samples of each input key (setpoint, reset put, bridge status) that Zenoh keeps for the
service between two collections, the newest ones. Inputs are queued in Zenoh, without a Python
callback, so that a flood costs the loop no interpreter time: at 50k setpoints/s, callbacks
holding the interpreter lock added 2-4 ms to the state-to-wrench p99 (bench/bench_flood.py).
Older samples of a flood are dropped by Zenoh before the service sees them, uncounted."""


@dataclass
class _Pending:
    """Inputs collected since the last state, applied together before the next one is answered.

    Setpoints: each is checked (a bad one is rejected and counted), and the newest valid one
    wins. Resets: merged into one. Bridge statuses: each in order (its
    driving rule looks at every change).
    """

    setpoint: bytes | None = None
    setpoints_superseded: int = 0
    reset: bytes | None = None
    reset_origin: str = ""
    resets_merged: int = 0
    bridge: list[bytes] = field(default_factory=list)

    def __bool__(self) -> bool:
        return self.setpoint is not None or self.reset is not None or bool(self.bridge)


class DpService:
    """Zenoh callbacks in, wrench and status out. All work happens on Zenoh's callback thread.

    Setpoints, reset puts and bridge statuses wait in Zenoh's queues (``INPUT_QUEUE``, the newest
    of each key), and are collected, checked and applied when the next state arrives, just before
    it is answered (a flood costs one application per period, the newest setpoint winning). Each
    applied input is published on ``{ns}/controller/input`` with the step it applied at, so a
    recording tells ``hil replay`` exactly where each one took effect.
    """

    def __init__(self, config: DpServiceConfig, session: Any) -> None:
        import zenoh

        self.cfg = config
        self.loop = ControllerLoop(config.controller, config.loop)
        self._lock = threading.Lock()
        self._reject_log = ThrottledLog(log)
        self._setpoint_log = ThrottledLog(log)
        self._reset_log = ThrottledLog(log)
        self._request_log = ThrottledLog(log)
        self._pending = _Pending()
        self._inputs_applied = 0
        self.sources = SourceFollower((Role.PLANT, Role.BRIDGE))
        self._foreign_log = ThrottledLog(log, burst=1, every_s=10.0)
        keys = config.keys
        reliable = {"congestion_control": zenoh.CongestionControl.BLOCK,
                    "reliability": zenoh.Reliability.RELIABLE}  # fmt: skip
        self._wrench_pub = session.declare_publisher(keys.wrench, express=True, **reliable)
        self._wrench_source = source_info(self._wrench_pub)
        self._status_pub = session.declare_publisher(keys.controller_status, **reliable)
        self._input_pub = session.declare_publisher(keys.controller_input, express=True, **reliable)
        queue = zenoh.handlers.RingChannel
        self._setpoints = session.declare_subscriber(keys.setpoint, queue(INPUT_QUEUE))
        self._reset_puts = session.declare_subscriber(keys.reset, queue(INPUT_QUEUE))
        self._bridge_statuses = session.declare_subscriber(keys.bridge_status, queue(INPUT_QUEUE))
        self._setpoint_queues = [self._setpoints]
        self._bridge_queues = [self._bridge_statuses]
        self.ros2 = None if config.ros2_domain is None else self._ros2_node(session, reliable)
        self._subs = [
            session.declare_subscriber(keys.state, self._on_state),
            self._setpoints,
            self._reset_puts,
            self._bridge_statuses,
            session.liveliness().declare_subscriber(keys.alive_any, self._on_peer, history=True),
            session.liveliness().declare_subscriber(
                keys.alive_sources, self._on_peer, history=True
            ),
        ]
        self._loop_live()
        self._queryable = session.declare_queryable(keys.reset, self._on_reset_query)
        # Declared last: once peers see the tokens, the subscriptions above are in place.
        self._source_token = session.liveliness().declare_token(
            keys.alive_source(Role.CONTROLLER, session.zid())
        )
        self._token = session.liveliness().declare_token(keys.alive(Role.CONTROLLER))

    def _ros2_node(self, session: Any, options: dict[str, Any]) -> Ros2Node:
        """The controller as the ROS 2 node ``dp_service``: its publishers mirrored on their
        rmw_zenoh keys, its inputs also taken from theirs."""
        keys = self.cfg.keys
        assert self.cfg.ros2_domain is not None
        node = Ros2Node(session, keys, "dp_service", self.cfg.ros2_domain)
        for attr, key, cls in (("_wrench_pub", keys.wrench, Wrench),
                               ("_status_pub", keys.controller_status, ControllerStatus),
                               ("_input_pub", keys.controller_input, ControllerInput)):  # fmt: skip
            plain = getattr(self, attr)
            setattr(self, attr, node.publisher(plain, key, cls.ros_type,
                                               TYPE_HASHES[cls.ros_type], **options))  # fmt: skip
        node.subscribe(keys.state, VehicleState.ros_type, TYPE_HASHES[VehicleState.ros_type],
                       self._on_state)  # fmt: skip
        for key, ros_type, queues in (
            (keys.setpoint, Setpoint.ros_type, self._setpoint_queues),
            (keys.bridge_status, BridgeStatus.ros_type, self._bridge_queues),
        ):
            queues.append(node.queue(key, ros_type, TYPE_HASHES[ros_type], INPUT_QUEUE))
        return node

    @property
    def steps(self) -> int:
        return self.loop.steps

    @property
    def rejects(self) -> Any:
        return self.loop.rejects

    def _on_reset_query(self, query: Any) -> None:
        origin = f"query on {query.key_expr}"
        with self._lock:
            self._queue_reset(b"", origin)
            self._request_log.info("reset requested (%s): the estimates are zeroed at the next "
                                   "state", origin)  # fmt: skip
        query.reply(self.cfg.keys.reset, b"reset")

    def _queue_reset(self, payload: bytes, origin: str) -> None:
        """Merge one reset request into the pending one; caller holds the lock."""
        p = self._pending
        if p.reset is not None:
            p.resets_merged += 1
        p.reset, p.reset_origin = payload, origin

    def _collect_inputs(self) -> None:
        """Check what Zenoh queued since the last collection and add it to the pending inputs;
        caller holds the lock."""
        p = self._pending
        for data in self._valid(_drain(*self._setpoint_queues), Setpoint, "setpoint"):
            if p.setpoint is not None:
                p.setpoints_superseded += 1
            p.setpoint = data
        for sample in _drain(self._reset_puts):
            payload = sample.payload.to_bytes()
            if payload in RESET_PAYLOADS:
                self._queue_reset(payload, f"put on {sample.key_expr}")
            else:
                self.loop.rejects.add("bad_reset")
                self._reject_log.warning("rejected reset: payload must be empty or b'reset', "
                                         "got %d bytes", len(payload))  # fmt: skip
        p.bridge.extend(self._valid(_drain(*self._bridge_queues), BridgeStatus, "bridge status"))

    def _valid(self, samples: list[Any], message: type[Message], what: str) -> Iterator[bytes]:
        """The payloads of ``samples`` that decode as ``message``; the others rejected, counted
        and logged; caller holds the lock."""
        for sample in samples:
            data = sample.payload.to_bytes()
            try:
                message.from_bytes(data)
            except EncodingError as e:
                self.loop.rejects.add(e.reason)
                self._reject_log.warning("rejected %s: %s", what, e)
                continue
            yield data

    def _on_peer(self, sample: Any) -> None:
        import zenoh

        joined = sample.kind == zenoh.SampleKind.PUT
        key = str(sample.key_expr)
        # No lock here: this runs on a Zenoh thread that a put under the lock may wait for.
        # The follower queues the event; the next state takes it into account.
        token = self.sources.on_token(key, joined)
        if token is None:
            if token_zid(key) is None:
                log.info("peer %s %s", "joined:" if joined else "left:", key)
        elif not joined and token[1] == self.sources.followed:
            log.warning("the state source followed (%s) lost its liveliness token: another live "
                        "source may now take its place", key)  # fmt: skip

    def _loop_live(self) -> None:
        """Tell the loop whether the followed state source is live; caller holds the lock (or
        is the constructor)."""
        self.loop.on_source_liveliness(self.sources.followed_live)

    def _refuse_state(self, source: str) -> None:
        """A state from a source that is not followed: counted, logged; caller holds the lock."""
        self.loop.rejects.add("foreign_state_source")
        self._foreign_log.warning(
            "refused a state from a second source %s (following %s, %s): %d refused so far",
            source or "without source id", self.sources.followed or "no source id",
            "live" if self.sources.followed_live else "no liveliness token",
            self.sources.refused)  # fmt: skip

    def _apply_pending(self) -> None:
        """Apply what arrived since the last state (the lock is held), publishing each input.

        Through ``ControllerLoop.apply_input``, as ``hil replay`` applies the published inputs.
        """
        p, self._pending = self._pending, _Pending()
        loop = self.loop
        for data in p.bridge:
            was = loop.driving
            why = loop.apply_input(ControllerInput.BRIDGE_STATUS, data)
            self._published(ControllerInput.BRIDGE_STATUS, data, 0)
            if why is not None:
                self._reset_log.info("adaptive estimates reset: %s", why)
            elif was is not False and not loop.driving:  # a change, or the first status
                log.warning("the bridge %s the vehicle: %s; the estimates are reset if it drives "
                            "it again %g s or more later", "does not drive" if was is None
                            else "no longer drives",
                            loop.not_driving_reason(BridgeStatus.from_bytes(data)),
                            self.cfg.loop.resume_reset_after_s)  # fmt: skip
        if p.reset is not None:
            loop.apply_input(ControllerInput.RESET, p.reset)
            self._published(ControllerInput.RESET, p.reset, p.resets_merged)
            self._reset_log.info("adaptive estimates reset (%s%s)", p.reset_origin,
                                 f"; {p.resets_merged} earlier requests merged into it"
                                 if p.resets_merged else "")  # fmt: skip
        if p.setpoint is not None:
            n = p.setpoints_superseded
            why = loop.apply_input(ControllerInput.SETPOINT, p.setpoint)
            self._published(ControllerInput.SETPOINT, p.setpoint, n, why or "")
            eta_d = np.round(Setpoint.from_bytes(p.setpoint).eta_d, 4).tolist()
            if why is not None:
                self._reject_log.warning("refused setpoint %s: %s", eta_d, why)
            else:
                self._setpoint_log.info("new setpoint: %s%s", eta_d,
                                        f" ({n} older ones superseded)" if n else "")  # fmt: skip

    def _published(self, kind: int, payload: bytes, superseded: int, refused: str = "") -> None:
        last = self.loop.last_stamp
        record = ControllerInput(stamp_ns=last or 0, after_state=last is not None,
                                 steps=self.loop.steps, sequence=self._inputs_applied, kind=kind,
                                 superseded=superseded, refused=refused,
                                 payload=payload)  # fmt: skip
        self._inputs_applied += 1
        self._input_pub.put(record.to_bytes())

    def _on_state(self, sample: Any) -> None:
        t_start = time.perf_counter_ns()
        data = sample.payload.to_bytes()
        source = sample_source(sample)
        with self._lock:
            loop = self.loop
            if source != self.sources.followed:
                admitted = self.sources.admit(source)
                if not admitted.accepted:
                    self._refuse_state(source)
                    return
                loop.on_new_source()
                log.info(
                    "following the states of %s (%s)",
                    source or "a source without id",
                    "live" if self.sources.followed_live else "no liveliness token",
                )
            self._loop_live()
            self._collect_inputs()
            if self._pending:
                self._apply_pending()
            payload = loop.answer_payload(data)
            if payload is None:
                self._reject_log.warning("rejected state: %s", loop.last_rejection)
                return
            self._wrench_pub.put(payload, source_info=self._wrench_source)
            if loop.fresh and loop.steps % self.cfg.status_every == 0:
                self._status_pub.put(loop.status_payload(time.perf_counter_ns() - t_start))


def _drain(*subscribers: Any) -> list[Any]:
    """The samples ring-channel subscribers hold now, oldest first per subscriber (an rmw_zenoh
    key's queue, ``Ros2Node.queue``, leaves out the dp-hil mirrors: their plain twins come too)."""
    samples = []
    for subscriber in subscribers:
        while (sample := subscriber.try_recv()) is not None:
            samples.append(sample)
    return samples
