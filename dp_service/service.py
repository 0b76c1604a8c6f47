"""dp-service: the controller on the Zenoh contract, a thin shell over ``ControllerLoop``.

It answers each ``{ns}/state`` with one ``{ns}/wrench`` stamped with that state's stamp and
publishes ``{ns}/controller/status``. ``{ns}/controller/reset`` (a put, or a query that gets a
reply) zeroes the adaptive estimates. So does ``{ns}/bridge/status`` when the bridge drives the
vehicle again after it was disarmed, neutral or stopped (``ControllerLoop.on_bridge_status``).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from dp_service.controller import ControllerConfig
from dp_service.loop import ControllerLoop, LoopSettings
from interfaces.errors import EncodingError
from interfaces.keys import Keys, Role
from interfaces.messages import BridgeStatus, Setpoint
from interfaces.throttle import ThrottledLog

__all__ = ["DpService", "DpServiceConfig"]

log = logging.getLogger("dp-service")

M = TypeVar("M", BridgeStatus, Setpoint)

RESET_PAYLOADS = (b"", b"reset")
"""What a put on ``{ns}/controller/reset`` may carry; anything else is rejected and counted."""


@dataclass(frozen=True, slots=True)
class DpServiceConfig:
    """Everything dp-service needs: the controller, the loop settings, keys, status rate."""

    controller: ControllerConfig
    loop: LoopSettings = field(default_factory=LoopSettings)
    keys: Keys = field(default_factory=Keys)
    status_every: int = 1


class DpService:
    """Zenoh callbacks in, wrench and status out. All work happens on Zenoh's callback thread."""

    def __init__(self, config: DpServiceConfig, session: Any) -> None:
        import zenoh

        self.cfg = config
        self.loop = ControllerLoop(config.controller, config.loop)
        self._lock = threading.Lock()
        self._reject_log = ThrottledLog(log)
        keys = config.keys
        reliable = {"congestion_control": zenoh.CongestionControl.BLOCK,
                    "reliability": zenoh.Reliability.RELIABLE}  # fmt: skip
        self._wrench_pub = session.declare_publisher(keys.wrench, express=True, **reliable)
        self._status_pub = session.declare_publisher(keys.controller_status, **reliable)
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

    def reset(self, why: str) -> None:
        with self._lock:
            self.loop.reset()
        log.info("adaptive estimates reset (%s)", why)

    def _on_reset_put(self, sample: Any) -> None:
        payload = bytes(sample.payload)
        if payload not in RESET_PAYLOADS:
            with self._lock:
                self.loop.rejects.add("bad_reset")
                self._reject_log.warning("rejected reset: payload must be empty or b'reset', "
                                         "got %d bytes", len(payload))  # fmt: skip
            return
        self.reset(f"put on {sample.key_expr}")

    def _on_reset_query(self, query: Any) -> None:
        self.reset(f"query on {query.key_expr}")
        query.reply(self.cfg.keys.reset, b"reset")

    def _decode(self, cls: type[M], sample: Any, what: str) -> M | None:
        """The sample's message, or None: rejected, counted under its reason and logged."""
        try:
            return cls.from_bytes(bytes(sample.payload))
        except EncodingError as e:
            with self._lock:
                self.loop.rejects.add(e.reason)
                self._reject_log.warning("rejected %s: %s", what, e)
            return None

    def _on_bridge_status(self, sample: Any) -> None:
        status = self._decode(BridgeStatus, sample, "bridge status")
        if status is None:
            return
        with self._lock:
            was = self.loop.driving
            why = self.loop.on_bridge_status(status)
            driving = self.loop.driving
        if why is not None:
            log.info("adaptive estimates reset: %s", why)
        elif was is not False and not driving:  # a change, or the first status
            log.warning("the bridge %s the vehicle: %s; the estimates are reset if it drives it "
                        "again %g s or more later", "does not drive" if was is None
                        else "no longer drives", self.loop.not_driving_reason(status),
                        self.cfg.loop.resume_reset_after_s)  # fmt: skip

    def _on_peer(self, sample: Any) -> None:
        import zenoh

        joined = sample.kind == zenoh.SampleKind.PUT
        log.info("peer %s %s", "joined:" if joined else "left:", sample.key_expr)

    def _on_setpoint(self, sample: Any) -> None:
        sp = self._decode(Setpoint, sample, "setpoint")
        if sp is None:
            return
        with self._lock:
            why = self.loop.on_setpoint(sp)
            if why is not None:
                self._reject_log.warning("refused setpoint %s: %s",
                                         np.round(sp.eta_d, 4).tolist(), why)

    def _on_state(self, sample: Any) -> None:
        t_start = time.perf_counter_ns()
        data = sample.payload.to_bytes()
        with self._lock:
            loop = self.loop
            payload = loop.answer_payload(data)
            if payload is None:
                self._reject_log.warning("rejected state: %s", loop.last_rejection)
                return
            self._wrench_pub.put(payload)
            if loop.fresh and loop.steps % self.cfg.status_every == 0:
                self._status_pub.put(loop.status_payload(time.perf_counter_ns() - t_start))
