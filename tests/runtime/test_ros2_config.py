"""The ``[ros2]`` table of a scenario: validated with the file and the field named, and
``--ros2`` over the file over ``ROS_DOMAIN_ID``."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from interfaces.errors import ConfigError
from interfaces.ros2 import Ros2Spec, gid, ros2_from_dict
from physics.scenario import Scenario, scenario_path
from runtime.ros2_node import add_ros2_argument, ros2_domain

PITCH90 = scenario_path("pitch90").read_text()


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_ros2_argument(p)
    return p.parse_args(list(argv))


def _scenario(tmp_path: Path, table: str) -> Path:
    path = tmp_path / "s.toml"
    # a table goes at the end; a top-level key before the file's first table
    path.write_text(PITCH90 + "\n" + table if table.startswith("[") else table + PITCH90)
    return path


@pytest.mark.parametrize(
    ("table", "needle"),
    [
        ("[ros2]\ndomain_id = 233\n", "ros2.domain_id: expected an integer 0..232, got 233"),
        ("[ros2]\ndomain_id = -1\n", "ros2.domain_id: expected an integer 0..232, got -1"),
        ('[ros2]\ndomain_id = "7"\n', "ros2.domain_id: expected an integer 0..232, got '7'"),
        ("[ros2]\ndomain_id = true\n", "ros2.domain_id: expected an integer 0..232, got True"),
        ('[ros2]\nenabled = "yes"\n', "ros2.enabled: expected true or false, got 'yes'"),
        ("[ros2]\ndomain = 7\n", "ros2.domain: unknown key (expected one of enabled, domain_id)"),
        ("ros2 = 7\n", "ros2: expected a table, got 7"),
    ],
)
def test_a_bad_ros2_table_is_refused_naming_file_and_field(
    tmp_path: Path, table: str, needle: str
) -> None:
    path = _scenario(tmp_path, table)
    with pytest.raises(ConfigError) as e:
        Scenario.from_toml(path)
    assert str(e.value) == f"{path}: {needle}"


def test_the_table_reads_and_round_trips(tmp_path: Path) -> None:
    sc = Scenario.from_toml(_scenario(tmp_path, "[ros2]\ndomain_id = 7\n"))
    assert sc.ros2 == Ros2Spec(enabled=True, domain_id=7)
    again = tmp_path / "again.toml"
    again.write_text(sc.to_toml())
    assert Scenario.from_toml(again).ros2 == sc.ros2
    assert Scenario.from_toml(scenario_path("pitch90")).ros2 == Ros2Spec()  # no table: off
    assert "[ros2]" not in Scenario.from_toml(scenario_path("pitch90")).to_toml()


@pytest.mark.parametrize(
    ("argv", "spec", "env", "want"),
    [
        ((), Ros2Spec(), "5", None),  # neither the flag nor the table: not a ROS 2 node
        ((), Ros2Spec(enabled=True, domain_id=7), "5", 7),  # the file
        ((), Ros2Spec(enabled=True), "5", 5),  # the file, no domain_id: ROS_DOMAIN_ID
        ((), Ros2Spec(enabled=True), "", 0),  # and without that, 0
        ((), Ros2Spec(enabled=False, domain_id=7), "5", None),  # the file turns it off
        (("--ros2",), Ros2Spec(enabled=False, domain_id=7), "5", 7),  # the flag turns it on
        (("--ros2",), Ros2Spec(), "5", 5),
        (("--ros2", "9"), Ros2Spec(enabled=True, domain_id=7), "5", 9),  # the flag's domain wins
        (("--ros2", "9"), None, "5", 9),  # a service started without a scenario
        ((), None, "5", None),
    ],
)
def test_the_flag_overrides_the_file_which_overrides_the_environment(
    monkeypatch: pytest.MonkeyPatch, argv: tuple[str, ...], spec: Ros2Spec | None, env: str,
    want: int | None,
) -> None:  # fmt: skip
    monkeypatch.setenv("ROS_DOMAIN_ID", env)
    assert ros2_domain(_args(*argv), spec) == want


def test_a_bad_ros_domain_id_is_named_with_where_it_was_asked_for(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("ROS_DOMAIN_ID", "300")
    with pytest.raises(ConfigError, match=r"^\[ros2\]: ROS_DOMAIN_ID: expected a ROS 2 domain"):
        ros2_domain(_args(), Ros2Spec(enabled=True))
    with pytest.raises(ConfigError, match=r"^--ros2: ROS_DOMAIN_ID: expected a ROS 2 domain"):
        ros2_domain(_args("--ros2"), None)
    assert ros2_domain(_args(), Ros2Spec(enabled=True, domain_id=3)) == 3  # not read then


def test_ros2_from_dict_without_a_table_is_off() -> None:
    assert ros2_from_dict(None, "f.toml") == Ros2Spec()
    assert ros2_from_dict({}, "f.toml") == Ros2Spec(enabled=True)


def test_the_gid_is_xxh3_128_low_then_high_little_endian() -> None:
    """xxHash's own test vector: XXH3_128bits of no input is high 0x99AA06D3014798D8, low
    0x6001C324468D497F."""
    assert gid("") == bytes.fromhex("7f498d4624c30160d8984701d306aa99")
    assert len(gid("@ros2_lv/0/abc/0/1/MP/%/%hil%bluerov2/plant_service")) == 16
