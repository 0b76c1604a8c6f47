"""A bad config is refused at start: exit code 2 and a message naming the file, field and
problem."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from physics.vehicle import vehicle_path

HEAVY = vehicle_path("bluerov2_heavy").read_text()


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True,
                          timeout=60, check=False)  # fmt: skip


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (("m = 13.5", "m = -13.5"), "[rigid_body] m: expected a value > 0, got -13.5"),
        (("m = 13.5", 'm = "heavy"'), "[rigid_body] m: expected a finite number, got 'heavy'"),
        (("inertia = [0.26, 0.23, 0.37]", "inertia = [0.26, -0.23, 0.37]"),
         "rigid_body.inertia: expected a positive definite inertia"),
        (("quadratic_damping = [141.0", "quadratic_damping = [-141.0"),
         "[hydrodynamics] quadratic_damping: expected values >= 0"),
        (("[hydrodynamics]", "[hydro]"), "hydro: unknown key (expected one of environment, "
         "hydrodynamics,"),
        # the four horizontal thrusters made vertical: nothing can push sideways (rank < 6)
        (("direction = [0.707, -0.707, 0.0]", "direction = [0.0, 0.0, 1.0]"), None),
    ],
)  # fmt: skip
def test_plant_service_refuses_a_bad_vehicle_file(edit: tuple[str, str], needle: str | None,
                                                  tmp_path: Path) -> None:  # fmt: skip
    text = HEAVY.replace(*edit)
    if needle is None:
        for d in ("[0.707, 0.707, 0.0]", "[-0.707, -0.707, 0.0]", "[-0.707, 0.707, 0.0]"):
            text = text.replace(f"direction = {d}", "direction = [0.0, 0.0, 1.0]")
        needle = "[thrusters] the configuration matrix has rank"
    bad = tmp_path / "bad_vehicle.toml"
    bad.write_text(text)
    out = _run("plant_service", "--vehicle", str(bad), "--steps", "1")
    assert out.returncode == 2
    assert str(bad) in out.stderr and needle in out.stderr, out.stderr


def test_dp_service_refuses_a_non_positive_definite_M(tmp_path: Path) -> None:
    rows = ",\n".join("[" + ", ".join("-1.0" if i == j else "0.0" for j in range(6)) + "]"
                      for i in range(6))  # fmt: skip
    bad = tmp_path / "ctrl.toml"
    bad.write_text(
        f"M = [\n{rows}]\n[gains]\nK1 = 2.0\nK2 = 60.0\ngamma_theta = 0.2\ngamma_d = 20.0\n"
    )
    out = _run("dp_service", "--config", str(bad))
    assert out.returncode == 2
    assert str(bad) in out.stderr and "M" in out.stderr and "positive definite" in out.stderr, (
        out.stderr
    )


def test_dp_service_refuses_a_negative_gain_naming_the_field(tmp_path: Path) -> None:
    src = (Path(__file__).parents[2] / "dp_service" / "configs" / "bluerov2_heavy.toml").read_text()
    bad = tmp_path / "ctrl.toml"
    bad.write_text(src.replace("K1 = 2.0", "K1 = -2.0").replace('vehicle = "bluerov2_heavy"',
                   f'vehicle = "{vehicle_path("bluerov2_heavy")}"'))  # fmt: skip
    out = _run("dp_service", "--config", str(bad))
    assert out.returncode == 2
    assert str(bad) in out.stderr and "K1" in out.stderr, out.stderr


def test_hil_run_refuses_a_bad_scenario(tmp_path: Path) -> None:
    bad = tmp_path / "s.toml"
    bad.write_text('duration = 10\nmode = "fast"\n[[setpoints]]\nt = 0.0\n')
    out = _run("hil", "run", str(bad), "--port", "0", "--no-record")
    assert out.returncode == 2
    assert f"{bad}: mode: expected 'lockstep' or 'realtime', got 'fast'" in out.stderr


@pytest.mark.parametrize("module", ["hil run", "plant_service"])
def test_a_bad_ros2_table_is_refused_at_start(tmp_path: Path, module: str) -> None:
    from physics.scenario import scenario_path

    bad = tmp_path / "s.toml"
    bad.write_text(scenario_path("pitch90").read_text() + "\n[ros2]\ndomain_id = 300\n")
    args = ["run", str(bad), "--port", "0", "--no-record"] if module == "hil run" else [
        "--scenario", str(bad), "--connect", "tcp/127.0.0.1:9"]  # fmt: skip
    out = _run(module.split()[0], *args)
    assert out.returncode == 2, out.stderr
    assert f"{bad}: ros2.domain_id: expected an integer 0..232, got 300" in out.stderr
    assert "Traceback" not in out.stderr
