"""plant-service: the simulated vehicle on the Zenoh contract. A thin shell over model + integrator.

It is the clock of a simulated run. It publishes ``{ns}/state`` at a fixed rate and applies each
``{ns}/wrench`` with a zero-order hold, clipped to what the thrusters can give.

- lockstep: publish state k, wait for the wrench stamped k, integrate one period, publish k+1.
  Deterministic; runs as fast as the loop allows. Stamps are simulated time (k * period).
- realtime: integrate on the monotonic clock; stamps are the clock's ns. A wrench older than
  ``wrench_timeout`` means zero thrust.

One controller per namespace: it applies the wrenches of one source only, by the rules of
:mod:`runtime.sources` (a source is live while its ``{ns}/alive/controller/<zid>`` token is
there). Another source's wrenches are refused, counted under ``foreign_wrench_source`` and
logged (its first wrench, then at most a line per 10 s); the summary names the source followed
and what was refused (``wrench_sources``). Its own states carry its source id, next to
``{ns}/alive/plant`` it declares ``{ns}/alive/plant/<zid>``.

Sensors and link (``physics.link``, set by the scenario's ``[sensors]`` and ``[link]``): the
state published is the measured, delayed one, stamped with the step it goes out at; a lost state
is not published (in lockstep the plant then steps on at once, the vehicle holding its last
command); each command reaches the vehicle through the wrench path. The true state then goes out
too, on ``{ns}/plant/truth`` (every step, lost ones included).
With ideal sensors and link (the default) nothing changes: no truth, the compiled lockstep step.
"""

from __future__ import annotations

import json
import logging
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from interfaces.arrays import Vec
from interfaces.errors import EncodingError
from interfaces.keys import Keys, Role
from interfaces.messages import (
    RejectCounter,
    VehicleState,
    Wrench,
    pack_state,
    pack_wrench,
    unpack_wrench,
)
from interfaces.ros2 import TYPE_HASHES
from physics.actuation import ActuationSpec, Actuator
from physics.link import LinkSpec, SensorSpec, channels
from physics.scenario import Mode
from physics.vehicle import VehicleParams
from plant_service import kernel
from plant_service.integrate import PeriodStepper
from runtime.clock import Clock, MonotonicClock
from runtime.histogram import LatencyHistogram
from runtime.ros2_node import Ros2Node
from runtime.sources import SourceFollower, sample_source, source_info
from runtime.throttle import ThrottledLog

__all__ = ["PlantConfig", "PlantService", "PlantStats"]

log = logging.getLogger("plant-service")

_MAX_BEHIND = 5
"""Realtime: more periods than this behind schedule (the process was stopped or starved) and the
schedule moves on instead of integrating the missed periods in a burst."""
_POLL_S = 0.05
"""Lockstep: how often the main thread looks at the loop (re-send, stop), s."""


@dataclass(frozen=True, slots=True)
class PlantConfig:
    """Everything plant-service needs; built by ``__main__`` from a scenario and flags.

    Attributes:
        vehicle: the simulated vehicle.
        mode: lockstep or realtime.
        rate_hz: state publication rate, Hz.
        plant_step: RK4 internal step, s.
        current: constant current, NED, m/s (3,).
        eta0, nu0: initial state (7,), (6,).
        steps: number of periods to run (None: until stopped).
        wrench_timeout: realtime: a wrench older than this is replaced by zero thrust, s.
        resend_after: lockstep: re-publish the state if no wrench came for this long, s.
        wait_for_controller: realtime: start the clock only once the controller is live
            (lockstep always waits).
        keys: the key expressions of this vehicle's namespace.
        ros2_domain: also a ROS 2 node on rmw_zenoh in this domain (runtime.ros2_node); None: not.
        link, sensors, seed: between the vehicle and the controller (``physics.link``).
        actuation: what the thrusters give of a wrench (``physics.actuation``).
    """

    vehicle: VehicleParams
    mode: Mode
    rate_hz: float
    plant_step: float
    current: Vec
    eta0: Vec
    nu0: Vec
    steps: int | None
    wrench_timeout: float = 0.1
    resend_after: float = 1.0
    wait_for_controller: bool = True
    keys: Keys = field(default_factory=Keys)
    ros2_domain: int | None = None
    link: LinkSpec = field(default_factory=LinkSpec)
    sensors: SensorSpec = field(default_factory=SensorSpec)
    seed: int = 0
    actuation: ActuationSpec = field(default_factory=ActuationSpec)

    @property
    def period_ns(self) -> int:
        """State period, ns."""
        return round(1e9 / self.rate_hz)


@dataclass(slots=True)
class PlantStats:
    """What happened in a run; written as JSON at exit when asked (``--summary``)."""

    steps: int = 0
    wrenches: int = 0
    stale_wrenches: int = 0
    late_periods: int = 0
    zero_thrust_periods: int = 0
    latencies: LatencyHistogram = field(default_factory=LatencyHistogram)
    resends: int = 0
    overruns: int = 0
    lost_states: int = 0
    wall_time_s: float = 0.0

    def as_dict(self, rejects: RejectCounter,
                sources: SourceFollower | None = None) -> dict[str, Any]:  # fmt: skip
        pct = self.latencies.percentile_us
        return {
            "steps": self.steps, "wrenches": self.wrenches, "stale_wrenches": self.stale_wrenches,
            "late_periods": self.late_periods, "zero_thrust_periods": self.zero_thrust_periods,
            "latency_us_p50": pct(50), "latency_us_p99": pct(99), "latency_us_max": pct(100),
            "resends": self.resends, "overruns": self.overruns, "lost_states": self.lost_states,
            "wall_time_s": self.wall_time_s,
            "rate_hz": self.steps / self.wall_time_s if self.wall_time_s > 0 else None,
            "rejected_total": rejects.total,
            "rejected": dict(zip(*rejects.as_lists(), strict=True)),
            "wrench_sources": None if sources is None else sources.summary(),
        }  # fmt: skip


class PlantService:
    """The simulated vehicle. ``run()`` blocks until the run ends or ``stop`` is set.

    In lockstep the whole step happens in the wrench callback (integrate, publish the next
    state): a hand-off to another thread would cost more than the step itself. The usual
    step, a wrench in the fixed layout answering the last state, is one compiled call from
    the wrench's bytes to the next state's (``kernel.lockstep_period``); anything else takes
    the general path, which decodes, names and counts what is wrong.
    """

    def __init__(self, config: PlantConfig, session: Any, *, clock: Clock | None = None) -> None:
        import zenoh

        self.cfg = config
        self.clock: Clock = clock or MonotonicClock()
        self.stats = PlantStats()
        self.rejects = RejectCounter()
        self._reject_log = ThrottledLog(log)
        self.sources = SourceFollower((Role.CONTROLLER,))
        self._foreign_log = ThrottledLog(log, burst=1, every_s=10.0)
        self._lock = threading.Lock()
        self._stepper = PeriodStepper(config.vehicle, config.current, config.period_ns / 1e9,
                                      h=config.plant_step)  # fmt: skip
        self._tau_min = config.vehicle.tau_min.tolist()
        self._tau_max = config.vehicle.tau_max.tolist()
        self._L, self._K = self._stepper.lockstep_constants(
            config.vehicle.tau_min, config.vehicle.tau_max
        )
        self._period_ns = config.period_ns
        self._x = np.concatenate([config.eta0, config.nu0])  # x = [p_n, q, nu]: its first 13 floats
        self._k = 0
        self._lockstep = config.mode is Mode.LOCKSTEP
        self._done = threading.Event()
        self._wrench: tuple[int, tuple[float, ...]] | None = None  # (stamp_ns, tau) last received
        self._wrench_rx_ns = 0
        self._pub_ns: dict[int, int] = {}  # state stamp -> publish time, for latency
        self._controller_alive = threading.Event()
        self._state_ch, self._wrench_ch = channels(config.link, config.sensors, config.rate_hz,
                                                   config.seed)  # fmt: skip
        self._ideal = self._state_ch.ideal and self._wrench_ch.ideal
        self._actuator = Actuator(config.actuation, config.vehicle, config.period_ns / 1e9)
        self._per_axis = config.actuation.per_axis
        self._measured: tuple[int, Vec | None] = (-1, None)  # (k, what the sensors gave at k)
        keys = config.keys
        reliable = {"congestion_control": zenoh.CongestionControl.BLOCK,
                    "reliability": zenoh.Reliability.RELIABLE}  # fmt: skip
        self._pub = session.declare_publisher(keys.state, express=True, **reliable)
        self._state_source = source_info(self._pub)
        self._applied_pub = session.declare_publisher(keys.applied_wrench, **reliable)
        self._truth_pub = None if self._ideal else session.declare_publisher(keys.truth, **reliable)
        self._sub = session.declare_subscriber(keys.wrench, self._on_wrench)
        self.ros2 = None
        if config.ros2_domain is not None:  # also the ROS 2 node plant_service (runtime.ros2_node)
            node = Ros2Node(session, keys, "plant_service", config.ros2_domain)
            odom, wrench = VehicleState.ros_type, Wrench.ros_type
            self._pub = node.publisher(self._pub, keys.state, odom, TYPE_HASHES[odom], **reliable)
            self._applied_pub = node.publisher(self._applied_pub, keys.applied_wrench, wrench,
                                               TYPE_HASHES[wrench], **reliable)  # fmt: skip
            node.subscribe(keys.wrench, wrench, TYPE_HASHES[wrench], self._on_wrench)
            self.ros2 = node
        self._alive_sub = session.liveliness().declare_subscriber(
            keys.alive(Role.CONTROLLER), self._on_controller, history=True
        )
        self._sources_sub = session.liveliness().declare_subscriber(
            f"{keys.alive(Role.CONTROLLER)}/*", self._on_controller_source, history=True
        )
        self._source_token = session.liveliness().declare_token(
            keys.alive_source(Role.PLANT, session.zid())
        )
        self._token = session.liveliness().declare_token(keys.alive(Role.PLANT))

    @property
    def state(self) -> Vec:
        """The current state x = [p_n, q, nu] (13,)."""
        with self._lock:
            return np.array(self._x[:13])

    # --- Zenoh callbacks (Zenoh's threads) -------------------------------------------------
    def _on_wrench(self, sample: Any) -> None:
        rx = self.clock.now_ns()
        data = sample.payload.to_bytes()
        source = sample_source(sample)
        if source != self.sources.followed and not self._admit(source):
            return
        if self._lockstep:
            with self._lock:
                if self._lockstep_period(data, rx):
                    return
        try:
            stamp, tau = w = unpack_wrench(data)
        except EncodingError as e:
            with self._lock:
                self.rejects.add(e.reason)
                self._reject_log.warning("rejected wrench: %s", e)
            return
        with self._lock:
            pub = self._pub_ns.pop(stamp, None)
            if pub is None:
                self.stats.stale_wrenches += 1
                return
            if self._lockstep and not self._done.is_set():
                self._lockstep_step(stamp, tau)  # first: the next state goes out sooner
            self._wrench = w
            self._wrench_rx_ns = rx
            self._answered(rx, pub)

    def _admit(self, source: str) -> bool:
        """A wrench from a source other than the followed one: take it (the follower moves to
        it) or refuse it (counted, logged)."""
        with self._lock:
            admitted = self.sources.admit(source)
            if not admitted.accepted:
                self.rejects.add("foreign_wrench_source")
                self._foreign_log.warning(
                    "refused a wrench from a second source %s (following %s): %d refused so far",
                    source or "without source id", self.sources.followed or "no source id",
                    self.sources.refused)  # fmt: skip
                return False
        log.info(
            "applying the wrenches of %s (%s)",
            source or "a source without id",
            "live" if self.sources.is_live(source) else "no liveliness token",
        )
        return True

    def _on_controller_source(self, sample: Any) -> None:
        import zenoh

        # no lock: a Zenoh thread a put under the lock may wait for (the follower queues it)
        self.sources.on_token(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

    def _on_controller(self, sample: Any) -> None:
        import zenoh

        if sample.kind == zenoh.SampleKind.PUT:
            log.info("controller joined (%s)", sample.key_expr)
            self._controller_alive.set()
        else:
            log.warning("controller left (%s)", sample.key_expr)
            self._controller_alive.clear()

    # --- the loop ----------------------------------------------------------------------------
    def _lockstep_period(self, data: bytes, rx: int) -> bool:
        """The usual lockstep step in one compiled call: ``data`` is the wrench for the last
        state. False, with nothing changed, when it is anything else (the general path then
        takes it); caller holds the lock."""
        if self._done.is_set() or not (self._ideal and self._per_axis):
            return False
        period = self._period_ns
        stamp = self._k * period
        r, payload = kernel.lockstep_period(data, self._x, self._L, self._K, stamp, stamp + period)
        if not payload.size:
            return False
        pub = self._pub_ns.pop(stamp, None)
        if pub is None:  # not published (cannot happen in lockstep): let the general path count it
            return False
        self._x = r
        self._k += 1
        self._send(stamp + period, payload.tobytes())
        self._stepped(stamp, tuple(r[kernel.R_TAU].tolist()) if r[kernel.R_CLIPPED] else None)
        self._answered(rx, pub)
        return True

    def _stepped(self, stamp: int, clipped: tuple[float, ...] | None) -> None:
        """After a lockstep step from the state stamped ``stamp`` (its successor already out):
        the applied wrench if it was ``clipped``, and the end of the run; caller holds the lock.

        The applied wrench goes out only when it differs from the command: the rest is implied,
        and a message per step would cost a tenth of the loop. It follows the state: it is a side
        channel, the loop waits on the state."""
        if clipped is not None:
            self._applied_pub.put(pack_wrench(stamp, clipped))
        if self.cfg.steps is not None and self._k >= self.cfg.steps:
            self._done.set()

    def _answered(self, rx: int, pub: int) -> None:
        """A wrench answered the state published at ``pub`` (received at ``rx``, ns)."""
        self.stats.wrenches += 1
        self.stats.latencies.add(rx - pub)

    def _publish(self, stamp_ns: int) -> bool:
        """Publish the current state with ``stamp_ns`` (what the sensors and the link give of it);
        False when the link lost it. Caller holds the lock."""
        x = self._x[:13].tolist()
        if self._ideal:
            self._send(stamp_ns, pack_state(stamp_ns, x[:7], x[7:]))
            return True
        k, y = self._measured
        if k != self._k:  # a re-sent state is the same measurement
            y = self._state_ch.measure(self._k, np.array(x))
            self._measured = (self._k, y)
            if self._truth_pub is not None:
                self._truth_pub.put(pack_state(stamp_ns, x[:7], x[7:]))
        if y is None:
            self.stats.lost_states += 1
            return False
        m = y.tolist()
        self._send(stamp_ns, pack_state(stamp_ns, m[:7], m[7:]))
        return True

    def _send(self, stamp_ns: int, payload: bytes) -> None:
        """Put a state payload stamped ``stamp_ns`` and note when, for its answer's latency."""
        self._pub_ns[stamp_ns] = self.clock.now_ns()
        self._pub.put(payload, source_info=self._state_source)
        self.stats.steps = self._k + 1
        if len(self._pub_ns) > 64:  # answers that never came: forget the oldest
            for s in sorted(self._pub_ns)[:-64]:
                del self._pub_ns[s]

    def _apply(self, tau: tuple[float, ...]) -> tuple[float, ...]:
        """What the thrusters give of ``tau``: each axis clipped to the vehicle's limits, or
        (``thrusters``) what the lagged, clipped thrusters give over this period."""
        if not self._per_axis:
            return tuple(self._actuator.apply(np.array(tau))[0].tolist())
        return tuple(map(min, map(max, tau, self._tau_min), self._tau_max))  # min(max(t, lo), hi)

    def _deliver(self, command: tuple[float, ...] | None) -> tuple[float, ...]:
        """The command that reaches the vehicle at this step (the wrench path of the link), given
        the controller's for it (None: none came)."""
        if self._ideal and command is not None:
            return command
        arrived = self._wrench_ch.deliver(self._k, None if command is None else np.array(command))
        return tuple(arrived.tolist())

    def _advance(self, stamp: int, tau: tuple[float, ...]) -> None:
        """Realtime: publish the applied ``tau`` and apply it over one period from the state
        stamped ``stamp``; caller holds the lock."""
        self._applied_pub.put(pack_wrench(stamp, tau))
        self._x = np.array(self._stepper.advance(self._x[:13], tau))
        self._k += 1

    def _lockstep_step(self, stamp: int, command: tuple[float, ...] | None) -> None:
        """Step from the state stamped ``stamp`` under the controller's ``command`` (None: none),
        publish the next; while the link loses the next state, step on (no answer can come)."""
        while True:
            tau = self._apply(self._deliver(command))
            self._x = np.array(self._stepper.advance(self._x[:13], tau))
            self._k += 1
            sent = self._publish(self._k * self._period_ns)
            self._stepped(stamp, tau if tau != command else None)
            if sent or self._done.is_set():
                return
            stamp, command = self._k * self._period_ns, None

    def run(self, stop: threading.Event) -> int:
        """Run the loop; returns a process exit code (0 on a clean end or stop)."""
        if self._lockstep or self.cfg.wait_for_controller:
            log.info("%s: waiting for the controller (%s)", self.cfg.mode.value,
                     self.cfg.keys.alive(Role.CONTROLLER))  # fmt: skip
            while not self._controller_alive.wait(0.5):
                if stop.is_set():
                    return 0
        t0 = self.clock.now_ns()
        if self._lockstep:
            self._run_lockstep(stop)
        else:
            self._run_realtime(stop)
        self.stats.wall_time_s = (self.clock.now_ns() - t0) / 1e9
        log.info("plant done: %d states in %.2f s", self.stats.steps, self.stats.wall_time_s)
        return 0

    def _run_lockstep(self, stop: threading.Event) -> None:
        """Publish state 0; the wrench callback does the rest. Re-send a state nobody answered.

        This thread only polls (every ``_POLL_S``): waking it on every step would cost the
        callback thread a context switch and the GIL each time.
        """
        cfg = self.cfg
        with self._lock:
            sent = self._publish(0)
            if cfg.steps == 0:
                return
            if not sent:
                self._lockstep_step(0, None)
        k, quiet = self._k, 0.0
        while not self._done.wait(_POLL_S) and not stop.is_set():
            if self._k != k:
                k, quiet = self._k, 0.0
                continue
            quiet += _POLL_S
            if quiet < cfg.resend_after:
                continue
            quiet = 0.0
            with self._lock:
                if self._k != k or self._done.is_set():
                    continue
                self.stats.resends += 1
                if not self._controller_alive.is_set():
                    log.warning("lockstep: no controller; holding at step %d", k)
                self._publish(k * cfg.period_ns)  # the same state, the same stamp

    def _run_realtime(self, stop: threading.Event) -> None:
        cfg = self.cfg
        period = cfg.period_ns
        timeout_ns = int(cfg.wrench_timeout * 1e9)
        zero = (0.0,) * 6
        start = self.clock.now_ns()
        zeroed = False
        while not stop.is_set():
            stamp = self.clock.now_ns()
            with self._lock:
                self._publish(stamp)
            if cfg.steps is not None and self._k >= cfg.steps:
                return
            if self.clock.sleep_until(start + (self._k + 1) * period, stop):
                return
            now = self.clock.now_ns()
            behind = (now - start) // period - (self._k + 1)
            if behind > _MAX_BEHIND:  # stopped or starved: skip, do not burst to catch up
                log.warning("realtime: %d periods behind (%.0f ms): skipping them", behind,
                            behind * period / 1e6)  # fmt: skip
                self.stats.overruns += 1
                start += behind * period
            with self._lock:
                w, rx = self._wrench, self._wrench_rx_ns
                if w is None or w[0] < stamp:
                    self.stats.late_periods += 1
                    # -v names each one: where late periods cluster tells their cause
                    log.debug("realtime: period %d late: the newest wrench is for %s", self._k,
                              "no state yet" if w is None
                              else f"the state {(stamp - w[0]) / 1e6:.1f} ms older")  # fmt: skip
                fresh = w is not None and now - rx <= timeout_ns
                if not fresh:
                    self.stats.zero_thrust_periods += 1
                    if not zeroed and w is not None:
                        log.warning("no wrench for %.0f ms: zero thrust", (now - rx) / 1e6)
                    zeroed = True
                elif zeroed:
                    log.info("wrench stream back: thrust resumed")
                    zeroed = False
                command = w[1] if (fresh and w is not None) else zero
                self._advance(stamp, self._apply(self._deliver(command)))

    def write_summary(self, path: str | Path) -> None:
        """Write the run's figures as JSON (hil run reads it)."""
        Path(path).write_text(json.dumps(self.stats.as_dict(self.rejects, self.sources), indent=2))
