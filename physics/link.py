"""What lies between the vehicle and the controller: sensors, the link's delays and dropouts.

Both loops use these objects, plant-service and the in-process loop (``hil.sim``), so the two
agree sample for sample. Time is the control step k (period ``1 / rate_hz``): each object is fed
once per step, in step order, and returns what the other side gets at that step. Nothing here does
I/O, reads a clock or mutates an argument; the random draws come from a ``numpy`` Generator
seeded by the scenario (``channels``), so a lockstep run is deterministic.

State path (``StateChannel.measure``), in this order:

1. sensors: each quantity (position NED m, attitude, body linear velocity m/s, body rates) is
   sampled at its own rate (every ``round(rate_hz / q.rate_hz)`` steps) and held between
   samples; a sample is the true value plus a random-walk bias (``bias_walk``, unit/sqrt(s),
   stepped at each sample) plus white noise (``noise``, 1 sigma). Attitude errors are a body
   rotation vector (deg) applied as q (x) exp(dtheta / 2); rates are in deg/s in the file.
2. link: the sample of step k - n_k arrives at step k, n_k = round((delay + U(0, jitter)) *
   rate_hz) control periods, never older than the one delivered before (a link keeps order); the
   samples before the first are the first.
3. dropout: with probability ``dropout`` the delivered sample is lost (``measure`` returns None;
   the controller then does not answer that step and the vehicle holds its last command).

Wrench path (``WrenchChannel.deliver``): the command of step k - m_k reaches the vehicle at step
k, m_k as n_k; a command lost (``dropout``) or missing (no answer) leaves the previous one held;
zero until the first arrives.

Delays are whole control periods: each side changes its output once a period, so a delay between
two multiples of the period behaves as the nearest one. With every setting at its default
(``LinkSpec()``, ``SensorSpec()``) both channels return their input unchanged and draw nothing.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from interfaces.arrays import Vec
from interfaces.errors import ConfigError
from physics.quaternion import quat_multiply

__all__ = ["LinkSpec", "PathSpec", "QuantitySpec", "SensorSpec", "StateChannel", "WrenchChannel",
           "channels", "link_from_dict", "sensors_from_dict"]  # fmt: skip

MAX_DELAY_S = 10.0
"""Largest delay plus jitter of a path, s."""

QUANTITIES = ("position", "attitude", "velocity", "rate")
"""The sensed quantities, in the order of the state: p_n (m), q (deg of error), v (m/s), omega
(deg/s in the file)."""
_SLICES = (slice(0, 3), slice(3, 7), slice(7, 10), slice(10, 13))
_SCALE = (1.0, math.pi / 180.0, 1.0, math.pi / 180.0)
"""File units to state units: deg and deg/s to rad and rad/s."""


@dataclass(frozen=True, slots=True)
class PathSpec:
    """One direction of the link. delay, jitter in s (jitter: a uniform extra in [0, jitter]);
    dropout: probability a message is lost, in [0, 1)."""

    delay: float = 0.0
    jitter: float = 0.0
    dropout: float = 0.0

    @property
    def ideal(self) -> bool:
        return self.delay == 0.0 and self.jitter == 0.0 and self.dropout == 0.0


@dataclass(frozen=True, slots=True)
class LinkSpec:
    """The ``[link]`` table: ``state`` (plant to controller), ``wrench`` (controller to
    plant)."""

    state: PathSpec = field(default_factory=PathSpec)
    wrench: PathSpec = field(default_factory=PathSpec)

    @property
    def ideal(self) -> bool:
        return self.state.ideal and self.wrench.ideal


@dataclass(frozen=True, slots=True)
class QuantitySpec:
    """One sensed quantity. rate_hz: sample rate (None: every control period); noise: white, 1
    sigma; bias_walk: random-walk intensity per sqrt(s). Units: m, deg, m/s, deg/s."""

    rate_hz: float | None = None
    noise: float = 0.0
    bias_walk: float = 0.0

    @property
    def ideal(self) -> bool:
        return self.rate_hz is None and self.noise == 0.0 and self.bias_walk == 0.0


@dataclass(frozen=True, slots=True)
class SensorSpec:
    """The ``[sensors]`` table: one ``QuantitySpec`` per quantity (``QUANTITIES``)."""

    position: QuantitySpec = field(default_factory=QuantitySpec)
    attitude: QuantitySpec = field(default_factory=QuantitySpec)
    velocity: QuantitySpec = field(default_factory=QuantitySpec)
    rate: QuantitySpec = field(default_factory=QuantitySpec)

    @property
    def ideal(self) -> bool:
        return all(getattr(self, q).ideal for q in QUANTITIES)


def _periods(seconds: float, rate_hz: float) -> int:
    return round(seconds * rate_hz)


class _Delay:
    """The delay-and-order rule shared by both paths: which earlier step arrives now."""

    __slots__ = ("_buf", "_last", "_n0", "_nj", "_rng", "_spec")

    def __init__(self, spec: PathSpec, rate_hz: float, rng: np.random.Generator) -> None:
        self._spec, self._rng = spec, rng
        self._n0 = spec.delay * rate_hz
        self._nj = spec.jitter * rate_hz
        self._last = -1
        depth = math.ceil((spec.delay + spec.jitter) * rate_hz) + 2
        self._buf: deque[tuple[int, Any]] = deque(maxlen=depth)

    def push(self, k: int, item: Any) -> Any:
        """Store step k's ``item``; return the one that arrives at step k (None: nothing yet)."""
        self._buf.append((k, item))
        n = self._n0 + (self._rng.uniform(0.0, self._nj) if self._nj > 0.0 else 0.0)
        j = max(k - round(n), self._last, self._buf[0][0])
        self._last = j
        for i, it in self._buf:
            if i == j:
                return it
        return None  # unreachable: j lies in the buffer's range

    def lost(self) -> bool:
        p = self._spec.dropout
        return p > 0.0 and bool(self._rng.random() < p)


class StateChannel:
    """Sensors and the state path of the link (module docstring); one per run."""

    __slots__ = ("_bias", "_delay", "_held", "_ideal", "_n", "_rate_hz", "_rng", "_spec")

    def __init__(self, sensors: SensorSpec, path: PathSpec, rate_hz: float,
                 rng: np.random.Generator) -> None:  # fmt: skip
        self._spec = [getattr(sensors, q) for q in QUANTITIES]
        self._ideal = sensors.ideal and path.ideal
        self._rate_hz = rate_hz
        self._n = [1 if q.rate_hz is None else max(1, round(rate_hz / q.rate_hz))
                   for q in self._spec]  # fmt: skip
        self._bias = [np.zeros(3) for _ in QUANTITIES]
        self._held: list[Vec | None] = [None] * len(QUANTITIES)
        self._rng = rng
        self._delay = _Delay(path, rate_hz, rng)

    @property
    def ideal(self) -> bool:
        """True when ``measure`` returns the true state itself at every step."""
        return self._ideal

    def measure(self, k: int, x: Vec) -> Vec | None:
        """What the controller receives at step k, given the true state ``x`` (13,) =
        [p_n, q, nu] at step k: a new (13,) array, or None when the message is lost."""
        if self._ideal:
            return x
        sample = self._sense(k, x)
        delivered: Vec = self._delay.push(k, sample)
        if self._delay.lost():
            return None
        return delivered

    def _sense(self, k: int, x: Vec) -> Vec:
        out = np.array(x, dtype=np.float64)
        for i, spec in enumerate(self._spec):
            if spec.ideal:
                continue
            held = self._held[i]
            if held is None or k % self._n[i] == 0:
                held = self._held[i] = self._sample(i, spec, x)
            out[_SLICES[i]] = held
        return out

    def _sample(self, i: int, spec: QuantitySpec, x: Vec) -> Vec:
        """A new sample of quantity i of the true state ``x``; steps its bias."""
        scale = _SCALE[i]
        if spec.bias_walk > 0.0:
            step = spec.bias_walk * scale * math.sqrt(self._n[i] / self._rate_hz)
            self._bias[i] = self._bias[i] + step * self._rng.standard_normal(3)
        err = self._bias[i]
        if spec.noise > 0.0:
            err = err + spec.noise * scale * self._rng.standard_normal(3)
        if i == 1:
            return _rotate(x[3:7], err)
        return x[_SLICES[i]] + err


def _rotate(q: Vec, dtheta: Vec) -> Vec:
    """q (x) exp(dtheta / 2): q perturbed by the body rotation vector dtheta (rad), unit norm."""
    a = float(np.linalg.norm(dtheta))
    if a == 0.0:
        return np.array(q, dtype=np.float64)
    dq = np.concatenate([[math.cos(0.5 * a)], math.sin(0.5 * a) / a * dtheta])
    out = quat_multiply(q, dq)
    return out / float(np.linalg.norm(out))


class WrenchChannel:
    """The wrench path of the link (module docstring); one per run."""

    __slots__ = ("_delay", "_held", "_ideal")

    def __init__(self, path: PathSpec, rate_hz: float, rng: np.random.Generator) -> None:
        self._ideal = path.ideal
        self._delay = _Delay(path, rate_hz, rng)
        self._held: Vec = np.zeros(6)

    @property
    def ideal(self) -> bool:
        """True when ``deliver`` returns the command itself at every step."""
        return self._ideal

    def deliver(self, k: int, tau: Vec | None) -> Vec:
        """The command that reaches the vehicle at step k, given the controller's command for
        step k (None: it sent none). A (6,) array, N and N m; the caller must not change it."""
        if self._ideal and tau is not None:
            return tau
        sent = None if tau is None or self._delay.lost() else np.array(tau, dtype=np.float64)
        arrived = self._delay.push(k, sent)
        if arrived is not None:
            self._held = arrived
        return self._held


def channels(link: LinkSpec, sensors: SensorSpec, rate_hz: float,
             seed: int) -> tuple[StateChannel, WrenchChannel]:  # fmt: skip
    """The two channels of one run; each draws from its own stream of ``seed``, so changing one
    path's settings does not change the other's draws."""
    s_state, s_wrench = np.random.SeedSequence(seed).spawn(2)
    return (StateChannel(sensors, link.state, rate_hz, np.random.default_rng(s_state)),
            WrenchChannel(link.wrench, rate_hz, np.random.default_rng(s_wrench)))  # fmt: skip


# --- the scenario tables ---------------------------------------------------------------------


def _table(d: object, where: str, path: str, allowed: tuple[str, ...]) -> dict[str, Any]:
    if not isinstance(d, dict):
        msg = f"{path}: {where}: expected a table, got {d!r}"
        raise ConfigError(msg)
    unknown = sorted(set(d) - set(allowed))
    if unknown:
        msg = (f"{path}: {where}.{unknown[0]}: unknown key (expected one of "
               f"{', '.join(sorted(allowed))})")  # fmt: skip
        raise ConfigError(msg)
    return d


def _number(d: dict[str, Any], key: str, default: float, field_: str, path: str, lo: float,
            hi: float, hi_open: bool = False) -> float:  # fmt: skip
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        msg = f"{path}: {field_}: expected a finite number, got {v!r}"
        raise ConfigError(msg)
    if v < lo or v > hi or (hi_open and v == hi):
        msg = (f"{path}: {field_}: expected a number in [{lo:g}, {hi:g}{')' if hi_open else ']'}"
               f", got {v!r}")  # fmt: skip
        raise ConfigError(msg)
    return float(v)


def link_from_dict(d: object, path: str) -> LinkSpec:
    """The ``[link]`` table: ``[link.state]`` and ``[link.wrench]``, each with delay, jitter (s)
    and dropout (probability); ConfigError names the file and the field."""
    t = _table(d, "link", path, ("state", "wrench"))
    paths = {}
    for name in ("state", "wrench"):
        where = f"link.{name}"
        p = _table(t.get(name, {}), where, path, tuple(f.name for f in fields(PathSpec)))
        delay = _number(p, "delay", 0.0, f"{where}.delay", path, 0.0, MAX_DELAY_S)
        jitter = _number(p, "jitter", 0.0, f"{where}.jitter", path, 0.0, MAX_DELAY_S - delay)
        dropout = _number(p, "dropout", 0.0, f"{where}.dropout", path, 0.0, 1.0, hi_open=True)
        paths[name] = PathSpec(delay=delay, jitter=jitter, dropout=dropout)
    return LinkSpec(**paths)


def sensors_from_dict(d: object, path: str, rate_hz: float) -> SensorSpec:
    """The ``[sensors]`` table: ``[sensors.position]`` etc. (``QUANTITIES``), each with rate_hz
    (at most the control rate), noise and bias_walk; ConfigError names the file and the field."""
    t = _table(d, "sensors", path, QUANTITIES)
    out = {}
    for name in QUANTITIES:
        where = f"sensors.{name}"
        q = _table(t.get(name, {}), where, path, tuple(f.name for f in fields(QuantitySpec)))
        rate = None
        if "rate_hz" in q:
            rate = _number(q, "rate_hz", 0.0, f"{where}.rate_hz", path, 0.0, rate_hz)
            if rate == 0.0:
                msg = f"{path}: {where}.rate_hz: expected a rate > 0 Hz, got {q['rate_hz']!r}"
                raise ConfigError(msg)
        noise = _number(q, "noise", 0.0, f"{where}.noise", path, 0.0, 1e3)
        walk = _number(q, "bias_walk", 0.0, f"{where}.bias_walk", path, 0.0, 1e3)
        out[name] = QuantitySpec(rate_hz=rate, noise=noise, bias_walk=walk)
    return SensorSpec(**out)
