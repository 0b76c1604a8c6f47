"""hil margin: the bisection and the scenarios it tries (the full search is in the soak run)."""

from __future__ import annotations

import math

import pytest

from dp_service.configs import load_controller_config
from hil.__main__ import main
from hil.margin import _largest, with_loop_delay, with_state_hold
from physics.scenario import load_scenario


@pytest.mark.parametrize(("lo", "edge", "expected"),
                         [(0, 37, 37), (0, 0, 0), (0, 100, 100), (0, -1, None), (5, 6, 6),
                          (5, 5, 5), (5, 49, 49)])  # fmt: skip
def test_the_search_finds_the_last_n_that_settles_in_log_steps_of_its_distance(
        lo: int, edge: int, expected: int | None) -> None:  # fmt: skip
    tried: list[int] = []

    def ok(n: int) -> bool:
        tried.append(n)
        return n <= edge

    assert _largest(ok, lo, 100) == expected
    assert len(set(tried)) == len(tried)
    # galloping from lo, then bisecting: about 2 log2 of the distance from lo
    assert len(tried) <= 2 * math.ceil(math.log2(max(edge, lo) - lo + 2)) + 1
    if (lo, edge) == (5, 6):  # a margin next to the start: three runs (bisection: seven)
        assert tried == [5, 6, 7]


def test_the_loop_delay_is_split_as_the_scenarios_own_and_all_on_the_state_without() -> None:
    tether = load_scenario("tether")  # 60 ms state, 40 ms wrench, at 50 Hz
    sc = with_loop_delay(tether, 10)
    assert (sc.link.state.delay, sc.link.wrench.delay) == (0.12, pytest.approx(0.08))
    assert sc.link.state.jitter == tether.link.state.jitter
    assert sc.link.wrench.dropout == tether.link.wrench.dropout
    assert sc.sensors == tether.sensors and sc.actuation == tether.actuation
    p = with_loop_delay(load_scenario("pitch90"), 7)
    assert (p.link.state.delay, p.link.wrench.delay) == (0.07, 0.0)


def test_a_state_hold_samples_every_quantity_at_the_lower_rate_keeping_its_noise() -> None:
    tether = load_scenario("tether")  # 50 Hz; position at 5 Hz, velocity at 8 Hz
    sc = with_state_hold(tether, 5)
    for name, rate in (("position", 5.0), ("attitude", 10.0), ("velocity", 8.0), ("rate", 10.0)):
        q, q0 = getattr(sc.sensors, name), getattr(tether.sensors, name)
        assert q.rate_hz == rate and (q.noise, q.bias_walk) == (q0.noise, q0.bias_walk)
    assert with_state_hold(load_scenario("pitch90"), 4).sensors.position.rate_hz == 25.0
    assert with_state_hold(tether, 1).sensors == tether.sensors


def test_a_bad_scenario_or_config_is_exit_2_naming_it(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["margin", str(tmp_path / "none.toml")]) == 2
    assert "none.toml" in capsys.readouterr().err
    assert main(["margin", "pitch90", "--config", str(tmp_path / "c.toml")]) == 2
    assert "c.toml" in capsys.readouterr().err


def test_both_searches_together_never_make_the_same_run_twice(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from hil import margin
    from physics.scenario import Scenario

    sc = Scenario.from_dict({
        "name": "t", "duration": 3.0, "rate_hz": 50.0,
        "initial": {"position": [0.2, 0.0, 0.0], "rpy_deg": [0.0, 0.0, 10.0]},
        "setpoints": [{"t": 0.0, "position": [0.0, 0.0, 0.0], "rpy_deg": [0.0, 0.0, 0.0]}],
        "criteria": {"position_m": 0.1, "attitude_deg": 5.0},
    })  # fmt: skip
    runs: list[str] = []
    real = margin.settles

    def counted(s: Scenario, c: margin.ControllerConfig) -> bool:
        runs.append(s.to_toml() + repr(c.predictor_delay))
        return real(s, c)

    monkeypatch.setattr(margin, "settles", counted)
    m = margin.find_margins(sc, load_controller_config(sc.controller))
    assert m.delay_s is not None and m.min_rate_hz is not None
    assert m.runs == len(runs) == len(set(runs))
    # the rate search's first step, the scenario as it is, was the delay search's first run
    assert runs[0] == sc.to_toml() + repr(0.0)
