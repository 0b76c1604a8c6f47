"""dp-service: the controller on the Zenoh contract, a thin shell over ``ControllerLoop``.

It answers each ``{ns}/state`` with one ``{ns}/wrench`` stamped with that state's stamp and
publishes ``{ns}/controller/status``. ``{ns}/setpoint`` sets the pose to hold.
``{ns}/controller/reset`` (a put, or a query that gets a reply) zeroes the adaptive estimates. So
does ``{ns}/bridge/status`` when the bridge drives the vehicle again after it was disarmed,
neutral or stopped (``ControllerLoop.on_bridge_status``). Those inputs take effect at the next
state, and each is published on ``{ns}/controller/input`` as it does (``DpService``).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from dp_service.controller import ControllerConfig
from dp_service.loop import ControllerLoop, LoopSettings
from interfaces.errors import EncodingError
from interfaces.keys import Keys, Role
from interfaces.messages import BridgeStatus, ControllerInput, Setpoint
from interfaces.throttle import ThrottledLog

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


_MAX_PENDING_BRIDGE: Final = 64
"""Bridge statuses kept between two states (it sends about one a second); older ones are dropped."""


@dataclass
class _Pending:
    """Inputs received since the last state, applied together before the next one is answered.

    Setpoints: each is checked as it arrives (a bad one is rejected and counted), and the newest
    wins. Resets: merged into one. Bridge statuses: each in order (its driving rule looks at
    every change), at most ``_MAX_PENDING_BRIDGE``.
    """

    setpoint: bytes | None = None
    setpoints_superseded: int = 0
    reset: bytes | None = None
    reset_origin: str = ""
    resets_merged: int = 0
    bridge: deque[bytes] = field(default_factory=lambda: deque(maxlen=_MAX_PENDING_BRIDGE))

    def __bool__(self) -> bool:
        return self.setpoint is not None or self.reset is not None or bool(self.bridge)


class DpService:
    """Zenoh callbacks in, wrench and status out. All work happens on Zenoh's callback thread.

    Setpoints, resets and bridge statuses are checked as they arrive and applied just before the
    next state is answered (a flood costs one application per period, the newest setpoint
    winning), each published on ``{ns}/controller/input`` with the step it applied at, so a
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
        keys = config.keys
        reliable = {"congestion_control": zenoh.CongestionControl.BLOCK,
                    "reliability": zenoh.Reliability.RELIABLE}  # fmt: skip
        self._wrench_pub = session.declare_publisher(keys.wrench, express=True, **reliable)
        self._status_pub = session.declare_publisher(keys.controller_status, **reliable)
        self._input_pub = session.declare_publisher(keys.controller_input, express=True,
                                                    **reliable)  # fmt: skip
        self._subs = [
            session.declare_subscriber(keys.state, self._on_state),
            session.declare_subscriber(keys.setpoint, self._on_setpoint),
            session.declare_subscriber(keys.reset, self._on_reset_put),
            session.declare_subscriber(keys.bridge_status, self._on_bridge_status),
            session.liveliness().declare_subscriber(keys.alive_any, self._on_peer, history=True),
        ]
        self._queryable = session.declare_queryable(keys.reset, self._on_reset_query)
        # Declared last: once peers see the token, the subscriptions above are in place.
        self._token = session.liveliness().declare_token(keys.alive(Role.CONTROLLER))

    @property
    def steps(self) -> int:
        return self.loop.steps

    @property
    def rejects(self) -> Any:
        return self.loop.rejects

    def _on_reset_put(self, sample: Any) -> None:
        payload = bytes(sample.payload)
        if payload not in RESET_PAYLOADS:
            with self._lock:
                self.loop.rejects.add("bad_reset")
                self._reject_log.warning("rejected reset: payload must be empty or b'reset', "
                                         "got %d bytes", len(payload))  # fmt: skip
            return
        self._queue_reset(payload, f"put on {sample.key_expr}")

    def _on_reset_query(self, query: Any) -> None:
        self._queue_reset(b"", f"query on {query.key_expr}")
        query.reply(self.cfg.keys.reset, b"reset")

    def _queue_reset(self, payload: bytes, origin: str) -> None:
        with self._lock:
            p = self._pending
            if p.reset is not None:
                p.resets_merged += 1
            p.reset, p.reset_origin = payload, origin
            self._request_log.info("reset requested (%s): the estimates are zeroed at the next "
                                   "state", origin)  # fmt: skip

    def _on_bridge_status(self, sample: Any) -> None:
        data = sample.payload.to_bytes()
        try:
            BridgeStatus.from_bytes(data)
        except EncodingError as e:
            with self._lock:
                self.loop.rejects.add(e.reason)
                self._reject_log.warning("rejected bridge status: %s", e)
            return
        with self._lock:
            bridge = self._pending.bridge
            if len(bridge) == bridge.maxlen:
                self.loop.rejects.add("bridge_status_overflow")
                self._reject_log.warning("dropped a bridge status: %d already wait for the next "
                                         "state", len(bridge))  # fmt: skip
            bridge.append(data)

    def _on_peer(self, sample: Any) -> None:
        import zenoh

        joined = sample.kind == zenoh.SampleKind.PUT
        log.info("peer %s %s", "joined:" if joined else "left:", sample.key_expr)

    def _on_setpoint(self, sample: Any) -> None:
        data = sample.payload.to_bytes()
        try:
            Setpoint.from_bytes(data)
        except EncodingError as e:
            with self._lock:
                self.loop.rejects.add(e.reason)
                self._reject_log.warning("rejected setpoint: %s", e)
            return
        with self._lock:
            p = self._pending
            if p.setpoint is not None:
                p.setpoints_superseded += 1
            p.setpoint = data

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
        with self._lock:
            if self._pending:
                self._apply_pending()
            loop = self.loop
            payload = loop.answer_payload(data)
            if payload is None:
                self._reject_log.warning("rejected state: %s", loop.last_rejection)
                return
            self._wrench_pub.put(payload)
            if loop.fresh and loop.steps % self.cfg.status_every == 0:
                self._status_pub.put(loop.status_payload(time.perf_counter_ns() - t_start))
