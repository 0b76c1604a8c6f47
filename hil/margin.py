"""``hil margin``: how much loop delay, and how slow a state stream, a scenario still settles with.

Both are found by bisection in the in-process loop (``hil.sim``), in whole control periods (the
loops' delays and sensor holds are whole periods):

- the delay margin: the largest loop delay D (state path plus wrench path) at which the run
  still settles inside the scenario's bands. D is split between the two paths as the scenario's
  own delays are (all of it on the state path when it has none); jitter, dropouts, sensors and
  actuation stay as the scenario has them.
- the rate margin: the lowest state rate, every sensed quantity sampled at it (or slower, when
  the scenario has it slower) and held between samples (a hold of n periods: rate_hz / n), at
  which the run still settles, with the scenario's own delays.

Bisection assumes that settling is monotone in the delay and in the hold (true of a loop that
loses its margin once, as this one does; a run that settles again beyond its first failure is
not looked for). The controller is the scenario's, or ``--config``. A delay guard in it
(``predictor_delay``) is told each loop delay tried, plus what the configured one has beyond the
scenario's own delays when it has some (a motor lag's share): the guard's delay is the known one.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass

from dp_service.config import ControllerConfig
from dp_service.configs import load_controller_config
from dp_service.predictor import MAX_PREDICTOR_DELAY_S
from physics.link import QUANTITIES, LinkSpec, PathSpec, SensorSpec
from physics.scenario import Scenario, load_scenario
from runtime import cli

__all__ = ["Margin", "delay_margin", "find_margins", "rate_margin", "settles"]

MAX_DELAY_S = 1.0
"""The longest loop delay tried, s."""


@dataclass(frozen=True, slots=True)
class Margin:
    """What ``find_margins`` found. delay_s: the largest loop delay that settles (None: not even
    the scenario's own link settles); min_rate_hz: the lowest state rate that settles (None:
    likewise); runs: simulations made; wall_time_s: how long it took."""

    delay_s: float | None
    min_rate_hz: float | None
    runs: int
    wall_time_s: float


def settles(sc: Scenario, cfg: ControllerConfig) -> bool:
    """The run ends finite and settled inside the scenario's bands (true state)."""
    from hil.sim import simulate  # here: every `hil` command builds the parser that imports us

    try:
        m = simulate(sc, controller=cfg).metrics()
    except ValueError:  # the state left the finite numbers: the law refused it
        return False
    return m.finite and m.position_settling_s is not None and m.attitude_settling_s is not None


def with_loop_delay(sc: Scenario, n: int) -> Scenario:
    """``sc`` with a loop delay of n control periods, split as its own delays are."""
    s, w = sc.link.state, sc.link.wrench
    total = s.delay + w.delay
    d = n / sc.rate_hz
    n_state = n if total == 0.0 else round(n * s.delay / total)
    state = PathSpec(n_state / sc.rate_hz, s.jitter, s.dropout)
    wrench = PathSpec(d - state.delay, w.jitter, w.dropout)
    return dataclasses.replace(sc, link=LinkSpec(state=state, wrench=wrench))


def with_state_hold(sc: Scenario, n: int) -> Scenario:
    """``sc`` with every sensed quantity sampled at most every n control periods (one already
    slower keeps its rate)."""
    out = {}
    for name in QUANTITIES:
        q = getattr(sc.sensors, name)
        own = sc.rate_hz if q.rate_hz is None else q.rate_hz
        out[name] = q if n == 1 else dataclasses.replace(q, rate_hz=min(own, sc.rate_hz / n))
    return dataclasses.replace(sc, sensors=SensorSpec(**out))


def _largest(ok: Callable[[int], bool], lo: int, hi: int) -> int | None:
    """The largest n in [lo, hi] with ok(n), assuming ok is true up to some n and false after;
    None when ok(lo) is false.

    It gallops up from lo (lo + 1, lo + 2, lo + 4, ...) to the first failure, then bisects
    between the last success and it: 2 log2(n - lo) runs or so, few when the answer is near lo,
    as it is here (a scenario's own link is seldom far inside its margin), where bisecting all of
    [lo, hi] would spend its first runs far beyond the margin."""
    if not ok(lo):
        return None
    good, step = lo, 1
    while True:
        n = min(lo + step, hi)
        if n == good:
            return good
        if not ok(n):
            bad = n
            break
        good, step = n, 2 * step
    while bad - good > 1:
        mid = (good + bad) // 2
        if ok(mid):
            good = mid
        else:
            bad = mid
    return good


def delay_margin(sc: Scenario, cfg: ControllerConfig, count: list[int]) -> float | None:
    """The largest loop delay (s) at which ``sc`` settles; ``count`` counts the runs."""

    own = sc.link.state.delay + sc.link.wrench.delay
    extra = max(0.0, cfg.predictor_delay - own) if own > 0.0 else 0.0

    def ok(n: int) -> bool:
        count[0] += 1
        c = cfg
        if cfg.predictor_delay:
            c = cfg.__reduce__()[0](
                predictor_delay=min(n / sc.rate_hz + extra, MAX_PREDICTOR_DELAY_S)
            )
        return settles(with_loop_delay(sc, n), c)

    n0 = round((sc.link.state.delay + sc.link.wrench.delay) * sc.rate_hz)
    n = _largest(ok, 0 if n0 == 0 else n0, round(MAX_DELAY_S * sc.rate_hz))
    if n is None and n0 > 0:
        n = _largest(ok, 0, n0 - 1)
    return None if n is None else n / sc.rate_hz


def rate_margin(sc: Scenario, cfg: ControllerConfig, count: list[int],
                as_is: bool | None = None) -> float | None:  # fmt: skip
    """The lowest state rate (Hz) at which ``sc`` settles; ``count`` counts the runs;
    ``as_is``: whether ``sc`` itself settles, when already known (None: run it)."""

    def ok(n: int) -> bool:
        if n == 1 and as_is is not None:
            return as_is
        count[0] += 1
        return settles(with_state_hold(sc, n), cfg)

    n = _largest(ok, 1, max(1, round(sc.rate_hz)))  # down to 1 Hz
    return None if n is None else sc.rate_hz / n


def find_margins(sc: Scenario, cfg: ControllerConfig) -> Margin:
    """Both margins of ``sc`` under ``cfg``."""
    t0 = time.perf_counter()
    count = [0]
    d = delay_margin(sc, cfg, count)
    own = round((sc.link.state.delay + sc.link.wrench.delay) * sc.rate_hz)
    # The rate search starts from the scenario as it is, which the delay search began with
    # (its own delay, the guard told that delay) unless the scenario has no delay of its own
    # and the guard is on: the delay search's zero then turned the guard off.
    as_is = None
    if own > 0 or not cfg.predictor_delay:
        as_is = d is not None and round(d * sc.rate_hz) >= own
    r = rate_margin(sc, cfg, count, as_is=as_is)
    return Margin(delay_s=d, min_rate_hz=r, runs=count[0], wall_time_s=time.perf_counter() - t0)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "scenario",
        type=cli.nonempty,
        help="built-in scenario name (e.g. pitch90) or path to a .toml",
    )
    p.add_argument(
        "--config",
        type=cli.nonempty,
        metavar="FILE.toml",
        help="controller config to use instead of the scenario's",
    )


def run_args(args: argparse.Namespace) -> int:
    """Print the margins; exit 0, or 1 when the scenario does not settle even as it is."""
    sc = load_scenario(args.scenario)
    cfg = load_controller_config(args.config or sc.controller)
    guard = f", delay guard {cfg.predictor_delay * 1e3:g} ms" if cfg.predictor_delay else ""
    print(f"scenario {sc.name}: {sc.description}")
    print(
        f"  controller {args.config or sc.controller}{guard}; {sc.duration:g} s at "
        f"{sc.rate_hz:g} Hz, bisection in whole periods ({1e3 / sc.rate_hz:g} ms)"
    )
    m = find_margins(sc, cfg)
    band = f"(< {sc.position_tol_m * 100:g} cm, < {sc.attitude_tol_deg:g} deg)"
    if m.delay_s is None:
        print(f"  delay margin: none: it does not settle {band} even without loop delay")
    else:
        print(
            f"  delay margin: settles {band} with up to {m.delay_s * 1e3:.0f} ms of loop delay"
            + (" (the most tried)" if m.delay_s >= MAX_DELAY_S else "")
        )
    if m.min_rate_hz is None:
        print(f"  rate margin: none: it does not settle {band} at {sc.rate_hz:g} Hz")
    else:
        print(f"  rate margin: settles with the state at down to {m.min_rate_hz:.3g} Hz")
    print(f"  {m.runs} runs in {m.wall_time_s:.1f} s wall")
    return 0 if m.delay_s is not None else 1
