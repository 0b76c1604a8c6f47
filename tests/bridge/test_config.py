"""The bridge config: the shipped file, defaults, flag overrides, errors naming file and field."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from bridge.config import (
    ARDUSUB_MANUAL,
    OutputMode,
    PilotTransport,
    PositionSource,
    builtin_bridge_configs,
    config_from_dict,
    load_bridge_config,
)
from interfaces.errors import ConfigError
from interfaces.keys import Keys


def test_shipped_config_is_the_bluerov2_heavy_on_ardusub() -> None:
    assert builtin_bridge_configs() == ["bluerov2_heavy"]
    c = load_bridge_config("bluerov2_heavy")
    assert c.path.endswith("bridge/configs/bluerov2_heavy.toml")
    assert (c.vehicle.name, c.n_thrusters) == ("BlueROV2 Heavy", 8)
    m = c.mavlink
    assert (m.connection, m.system_id, m.component_id, m.target_system, m.target_component) == (
        "udpin:0.0.0.0:14551",
        255,
        190,
        0,
        1,
    )
    assert (m.heartbeat_rate_hz, m.heartbeat_timeout, m.flight_mode, m.set_mode) == (
        1.0,
        3.0,
        ARDUSUB_MANUAL,
        True,
    )
    assert ARDUSUB_MANUAL == 19
    o = c.output
    assert (o.mode, o.rate_hz, o.wrench_timeout, o.voltage) == (OutputMode.PILOT, 50.0, 0.25, 16.0)
    assert (o.pilot.transport, o.pilot.joystick_gain) == (PilotTransport.MANUAL_CONTROL, 1.0)
    assert o.thrusters.channels == (1, 2, 3, 4, 5, 6, 7, 8)
    assert (o.thrusters.sense, o.thrusters.pwm_min, o.thrusters.pwm_max) == (None, 1100, 1900)
    t = c.telemetry
    assert (t.state_rate_hz, t.request_rate_hz, t.position_source) == (
        50.0,
        50.0,
        PositionSource.AUTO,
    )
    assert c.status_rate_hz == 1.0
    assert (c.dry_run, c.arm, c.keys) == (False, False, Keys())


def test_an_empty_table_takes_every_default() -> None:
    c = config_from_dict({})
    shipped = load_bridge_config()
    assert (c.mavlink, c.output, c.telemetry) == (shipped.mavlink, shipped.output,
                                                  shipped.telemetry)  # fmt: skip
    assert (c.vehicle.path, c.status_rate_hz, c.path) == (shipped.vehicle.path, 1.0, "<dict>")


def test_overrides_replace_file_values_and_keys_dry_run_arm_pass_through() -> None:
    overrides = {
        "output.rate_hz": (20.0, "--rate"),
        "mavlink.connection": ("udpout:10.0.0.2:14551", "--connection"),
        "output.pilot.joystick_gain": (0.5, "--joystick-gain"),
    }
    c = load_bridge_config(overrides=overrides, keys=Keys("lab/rov"), dry_run=True, arm=True)
    assert (c.output.rate_hz, c.mavlink.connection, c.output.pilot.joystick_gain) == (
        20.0,
        "udpout:10.0.0.2:14551",
        0.5,
    )
    assert (c.keys.namespace, c.dry_run, c.arm) == ("lab/rov", True, True)


def test_thrusters_mode_with_explicit_channels_and_sense() -> None:
    c = config_from_dict({"output": {"mode": "thrusters", "thrusters": {
        "channels": [11, 12, 13, 14, 15, 16, 17, 18], "sense": [1, -1, 1, -1, 1, -1, 1, -1],
        "pwm_min": 1200, "pwm_max": 1800}}})  # fmt: skip
    ts = c.output.thrusters
    assert c.output.mode is OutputMode.THRUSTERS
    assert ts.channels == (11, 12, 13, 14, 15, 16, 17, 18)
    assert ts.sense == (1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0)
    assert (ts.pwm_min, ts.pwm_max) == (1200, 1800)


def _error(data: dict[str, Any], tmp_path: Path, **kw: Any) -> str:
    f = tmp_path / "bridge.toml"
    lines = []

    def emit(prefix: str, table: dict[str, Any]) -> None:
        scalars = {k: v for k, v in table.items() if not isinstance(v, dict)}
        if prefix:
            lines.append(f"[{prefix}]")
        for k, v in scalars.items():
            lines.append(f"{k} = {_toml(v)}")
        for k, v in table.items():
            if isinstance(v, dict):
                emit(f"{prefix}.{k}" if prefix else k, v)

    emit("", data)
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError) as err:
        load_bridge_config(f, **kw)
    return str(err.value)


def _toml(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return repr(v)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (
            {"output": {"mode": "servo"}},
            "[output] mode: expected one of 'pilot', 'thrusters', got 'servo'",
        ),
        ({"output": {"rate_hz": 0.5}}, "[output] rate_hz: expected a number in [1, 400], got 0.5"),
        (
            {"output": {"wrench_timeout": "fast"}},
            "[output] wrench_timeout: expected a number in [0.01, 5], got 'fast'",
        ),
        (
            {"output": {"voltage": 24.0}},
            "[output] voltage: expected a number in [10, 20], got 24.0",
        ),
        (
            {"output": {"pilot": {"joystick_gain": 1.5}}},
            "[output.pilot] joystick_gain: expected a number in [0.1, 1], got 1.5",
        ),
        (
            {"output": {"pilot": {"transport": "mavros"}}},
            "[output.pilot] transport: expected one of 'manual_control', 'rc_override', "
            "got 'mavros'",
        ),
        (
            {"output": {"mode": "thrusters", "thrusters": {"channels": [1, 2, 3]}}},
            "[output.thrusters] channels: expected one channel per thruster (8 in BlueROV2 Heavy), "
            "got [1, 2, 3]",
        ),
        (
            {"output": {"thrusters": {"channels": [1, 2, 3, 4, 5, 6, 7, 7]}}},
            "[output.thrusters] channels: expected distinct channels, got [1, 2, 3, 4, 5, 6, 7, 7]",
        ),
        (
            {"output": {"thrusters": {"channels": [0, 2, 3, 4, 5, 6, 7, 8]}}},
            "[output.thrusters] channels: expected a list of RC channel numbers 1..18",
        ),
        (
            {"output": {"thrusters": {"sense": [1, 1]}}},
            "[output.thrusters] sense: expected 'ardusub' or a list of 8 values +1 or -1, "
            "got [1, 1]",
        ),
        (
            {"output": {"thrusters": {"pwm_max": 2000}}},
            "[output.thrusters] pwm_max: expected an integer 1501..1900, got 2000",
        ),
        ({"mavlink": {"system_id": 0}}, "[mavlink] system_id: expected an integer 1..255, got 0"),
        (
            {"mavlink": {"connection": "udpin:0.0.0.0"}},
            "[mavlink] connection: expected 'udpin:HOST:PORT' with a port 1..65535, got "
            "'udpin:0.0.0.0'",
        ),
        ({"mavlink": {"connection": ""}}, "[mavlink] connection: expected a pymavlink connection"),
        ({"mavlink": {"set_mode": 1}}, "[mavlink] set_mode: expected true or false, got 1"),
        (
            {"mavlink": {"heartbeat_timeout": 0.1}},
            "[mavlink] heartbeat_timeout: expected a number in [0.5, 60], got 0.1",
        ),
        (
            {"telemetry": {"position_source": "gps"}},
            "[telemetry] position_source: expected one of 'auto', 'local_position_ned', "
            "'odometry', got 'gps'",
        ),
        (
            {"telemetry": {"state_rate": 50}},
            "[telemetry]: unknown key 'state_rate' (expected one of odometry_timeout, "
            "position_source, request_rate_hz, state_rate_hz)",
        ),
        (
            {"outputs": {}},
            "the top level: unknown key 'outputs' (expected one of mavlink, output, "
            "status, telemetry, vehicle)",
        ),
        ({"vehicle": "no_such_vehicle"}, "vehicle: "),
    ],
)
def test_errors_name_the_file_and_field(data: dict[str, Any], message: str, tmp_path: Path) -> None:
    text = _error(data, tmp_path)
    assert text.startswith(f"{tmp_path / 'bridge.toml'}: "), text
    assert message in text, text


def test_an_override_error_names_the_flag() -> None:
    with pytest.raises(ConfigError) as err:
        load_bridge_config(overrides={"output.rate_hz": (1000.0, "--rate")})
    assert str(err.value).startswith("--rate (overriding ")
    assert str(err.value).endswith(
        "bluerov2_heavy.toml: [output] rate_hz): expected a number in [1, 400], got 1000.0"
    )


def test_missing_file_and_bad_toml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"nope\.toml: bridge config file not found \(built-in "
                       r"configs: bluerov2_heavy\)"):  # fmt: skip
        load_bridge_config(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[output\n")
    with pytest.raises(ConfigError, match=r"bad\.toml: not valid TOML"):
        load_bridge_config(bad)


def test_pilot_mode_needs_the_vectored_6dof_geometry(tmp_path: Path) -> None:
    # A vehicle file with the Heavy's thrusters in another order: ArduSub's factors no longer fit.
    src = Path(load_bridge_config().vehicle.path).read_text()
    units = src.split("[[thrusters.unit]]")
    swapped = units[0] + "[[thrusters.unit]]".join(["", units[5], *units[2:5], units[1],
                                                     *units[6:]])  # fmt: skip
    (tmp_path / "swapped.toml").write_text(swapped)
    text = _error({"vehicle": "swapped.toml"}, tmp_path)
    assert "[output] mode: the vehicle's thrusters do not fit ArduSub's VECTORED_6DOF" in text
    # the same vehicle is fine in thrusters mode with an explicit sense
    (tmp_path / "ok.toml").write_text(
        'vehicle = "swapped.toml"\n[output]\nmode = "thrusters"\n'
        "[output.thrusters]\nsense = [1, 1, 1, 1, 1, 1, 1, 1]\n"
    )
    c = load_bridge_config(tmp_path / "ok.toml")
    assert c.output.thrusters.sense == (1.0,) * 8
