"""dp-service: the controller on the Zenoh contract, a thin shell over ``ControllerLoop``.

It answers each ``{ns}/state`` with one ``{ns}/wrench`` stamped with that state's stamp and
publishes ``{ns}/controller/status``. ``{ns}/controller/reset`` (a put, or a query that gets a
reply) zeroes the adaptive estimates. So does ``{ns}/bridge/status`` when the bridge drives the
vehicle again after it was disarmed, neutral or stopped (``ControllerLoop.on_bridge_status``).

One plant per namespace: it follows one source of ``{ns}/state`` by the rules of
:mod:`interfaces.sources`. A source is live while its ``{ns}/alive/plant/<zid>`` or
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
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from dp_service.controller import ControllerConfig
from dp_service.loop import ControllerLoop, LoopSettings
from interfaces.errors import EncodingError
from interfaces.keys import Keys, Role
from interfaces.messages import BridgeStatus, Setpoint
from interfaces.sources import SourceFollower, sample_source, source_info, token_zid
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
        self.sources = SourceFollower((Role.PLANT, Role.BRIDGE))
        self._foreign_log = ThrottledLog(log, burst=1, every_s=10.0)
        keys = config.keys
        reliable = {"congestion_control": zenoh.CongestionControl.BLOCK,
                    "reliability": zenoh.Reliability.RELIABLE}  # fmt: skip
        self._wrench_pub = session.declare_publisher(keys.wrench, express=True, **reliable)
        self._wrench_source = source_info(self._wrench_pub)
        self._status_pub = session.declare_publisher(keys.controller_status, **reliable)
        self._subs = [
            session.declare_subscriber(keys.state, self._on_state),
            session.declare_subscriber(keys.setpoint, self._on_setpoint),
            session.declare_subscriber(keys.reset, self._on_reset_put),
            session.declare_subscriber(keys.bridge_status, self._on_bridge_status),
            session.liveliness().declare_subscriber(keys.alive_any, self._on_peer, history=True),
            session.liveliness().declare_subscriber(keys.alive_sources, self._on_peer,
                                                    history=True),
        ]
        self._loop_live()
        self._queryable = session.declare_queryable(keys.reset, self._on_reset_query)
        # Declared last: once peers see the tokens, the subscriptions above are in place.
        self._source_token = session.liveliness().declare_token(
            keys.alive_source(Role.CONTROLLER, session.zid()))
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
        source = sample_source(sample)
        with self._lock:
            loop = self.loop
            if source != self.sources.followed:
                admitted = self.sources.admit(source)
                if not admitted.accepted:
                    self._refuse_state(source)
                    return
                loop.on_new_source()
                log.info("following the states of %s (%s)", source or "a source without id",
                         "live" if self.sources.followed_live else "no liveliness token")
            self._loop_live()
            payload = loop.answer_payload(data)
            if payload is None:
                self._reject_log.warning("rejected state: %s", loop.last_rejection)
                return
            self._wrench_pub.put(payload, source_info=self._wrench_source)
            if loop.fresh and loop.steps % self.cfg.status_every == 0:
                self._status_pub.put(loop.status_payload(time.perf_counter_ns() - t_start))
