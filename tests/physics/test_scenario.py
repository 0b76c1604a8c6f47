"""Scenario files: validation with errors naming the field, and an exact TOML round trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from interfaces.errors import ConfigError
from physics.scenario import (
    Mode,
    Scenario,
    SetpointStep,
    builtin_scenarios,
    due_steps,
    is_due,
    load_scenario,
)


def test_builtin_scenarios_are_the_four_the_issue_names() -> None:
    assert {"pitch90", "schedule", "current", "wu_mismatch"} <= set(builtin_scenarios())


@pytest.mark.parametrize("name", builtin_scenarios())
def test_to_toml_round_trips_exactly(name: str, tmp_path: Path) -> None:
    a = load_scenario(name)
    p = tmp_path / "s.toml"
    p.write_text(a.to_toml())
    b = Scenario.from_toml(p)
    assert (a.name, a.duration, a.mode, a.rate_hz, a.plant_step, a.vehicle, a.controller) == (
        b.name, b.duration, b.mode, b.rate_hz, b.plant_step, b.vehicle, b.controller)  # fmt: skip
    assert np.array_equal(a.eta0, b.eta0) and np.array_equal(a.nu0, b.nu0)
    assert np.array_equal(a.current, b.current)
    assert [s.t for s in a.setpoints] == [s.t for s in b.setpoints]
    for x, y in zip(a.setpoints, b.setpoints, strict=True):
        assert np.array_equal(x.eta_d, y.eta_d)


def test_setpoint_schedule_lookup() -> None:
    sc = load_scenario("schedule")
    assert sc.mode is Mode.LOCKSTEP
    assert sc.steps == 6000
    np.testing.assert_array_equal(sc.setpoint_at(0.0)[:3], [2.0, 0.0, 0.0])
    np.testing.assert_array_equal(sc.setpoint_at(11.99)[:3], [2.0, 0.0, 0.0])
    np.testing.assert_array_equal(sc.setpoint_at(12.0)[:3], [2.0, 0.0, 1.0])
    np.testing.assert_array_equal(sc.setpoint_at(1e6)[:3], [0.0, 0.0, 0.0])


BASE = {"duration": 1.0, "setpoints": [{"t": 0.0}]}


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"duration": -1.0}, "duration: expected a number > 0"),
        ({"duration": "long"}, "duration: expected a finite number"),
        ({"mode": "fast"}, "mode: expected 'lockstep' or 'realtime'"),
        ({"rate_hz": 5000.0}, "rate_hz: expected at most 2000 Hz"),
        ({"plant_step": 0.01}, "plant_step: expected at most 0.005 s"),
        ({"current": [0.1, 0.2]}, "current: expected a list of 3 finite numbers"),
        ({"setpoints": []}, "setpoints: expected at least one"),
        ({"setpoints": [{"t": 1.0}]}, r"setpoints\[0\].t: expected the first setpoint at t = 0"),
        (
            {"initial": {"quaternion": [2.0, 0, 0, 0]}},
            "initial.quaternion: expected a unit quaternion",
        ),
        ({"initial": {"quaternion": [1.0, 0, 0, 0], "rpy_deg": [0, 0, 0]}}, "not both"),
        ({"setpoints": [{"t": 0.0, "rpy_deg": [0, float("nan"), 0]}]}, r"setpoints\[0\].rpy_deg"),
    ],
)
def test_bad_scenarios_are_refused_naming_the_field(change: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        Scenario.from_dict({**BASE, **change}, path="bad.toml")


def test_missing_file_lists_the_builtins(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"scenario file not found.*pitch90"):
        load_scenario(tmp_path / "nope.toml")


def test_due_steps_pops_what_is_due_in_order_and_leaves_the_rest() -> None:
    a, b, c = (SetpointStep(t, np.array([t, 0, 0, 1.0, 0, 0, 0])) for t in (0.0, 1.0, 2.0))
    pending = [a, b, c]
    assert due_steps(pending, 0.0) == [a] and pending == [b, c]
    assert not is_due(pending, 0.5) and due_steps(pending, 0.5) == [] and pending == [b, c]
    # t_rel from integer ns may land a hair before the step's float t: still due
    assert is_due(pending, 2.0 - 5e-10)
    assert due_steps(pending, 2.0 - 5e-10) == [b, c] and pending == []
    assert not is_due(pending, 10.0)
