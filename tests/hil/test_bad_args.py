"""Every command refuses a bad argument or scenario field at start: exit code 2, one line on
stderr naming the flag or the file and field, no traceback.

The table runs in one interpreter per command (a driver that calls its ``main(argv)`` case after
case and reports the exit code and stderr of each), so that a hundred cases cost four process
starts; the cases that need a real process of their own (the console scripts, a port in use, a
live dp-service) run as one.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from interfaces.messages import ControllerStatus, Setpoint, VehicleState, Wrench
from physics.vehicle import vehicle_path

HIL, PLANT, DP, BRIDGE = "hil.__main__", "plant_service.__main__", "dp_service.__main__", \
    "bridge.__main__"  # fmt: skip

# Calls MODULE.main(argv) for each argv read from stdin (a JSON list); prints a JSON list of
# {"code", "stderr"}. An exception other than SystemExit is printed as Python would at exit, so a
# case that leaks one shows "Traceback" in its stderr.
DRIVER = r"""
import contextlib, importlib, io, json, logging, sys, traceback

class Stderr:  # logging's handler writes wherever sys.stderr points at the time
    def write(self, s): return sys.stderr.write(s)
    def flush(self): sys.stderr.flush()

logging.basicConfig(stream=Stderr())
main = importlib.import_module(sys.argv[1]).main
results = []
for argv in json.load(sys.stdin):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as e:
            code = e.code
        except BaseException:
            code = None
            traceback.print_exc()
    results.append({"code": code, "stderr": err.getvalue()})
json.dump(results, sys.__stdout__)
"""

# Scenario files written into the test's folder ({d}); valid but for the line named.
SCENARIOS = {
    "unknown_key.toml": "duration = 7\ndurration = 7\n[[setpoints]]\nt = 0.0\n",
    "unknown_pose_key.toml": "duration = 7\n[[setpoints]]\nt = 0.0\nrpy = [0, 0, 0]\n",
    "unknown_criteria.toml": "duration = 7\n[criteria]\nposition = 1\n[[setpoints]]\nt = 0.0\n",
    "huge_duration.toml": "duration = 1e9\n[[setpoints]]\nt = 0.0\n",
    "many_steps.toml": "duration = 86400\nrate_hz = 1000\n[[setpoints]]\nt = 0.0\n",
    "huge_angle.toml": "duration = 7\n[[setpoints]]\nt = 0.0\nrpy_deg = [0, 1e308, 0]\n",
    "far_away.toml": "duration = 7\n[initial]\nposition = [1e6, 0, 0]\n[[setpoints]]\nt = 0.0\n",
    "fast.toml": "duration = 7\n[initial]\nnu = [0, 0, 0, 0, 0, 100]\n[[setpoints]]\nt = 0.0\n",
    "slash_name.toml": 'name = "a/b"\nduration = 7\n[[setpoints]]\nt = 0.0\n',
    "not_toml.toml": "duration = 7\n[[setpoints\n",
    "setpoints_number.toml": "duration = 7\nsetpoints = 3\n",
    "setpoint_not_table.toml": "duration = 7\nsetpoints = [1, 2]\n",
    "no_vehicle.toml": 'duration = 7\nvehicle = "nope.toml"\n[[setpoints]]\nt = 0.0\n',
    "ok.toml": "duration = 7\n[[setpoints]]\nt = 0.0\n",
}

RUN = ["run", "current", "--no-record", "--log-dir", "{d}/logs"]
SETPOINT = ["setpoint", "0", "0", "0", "0", "0", "0", "--wait", "0.1"]

# (module, argv, what stderr must name); {d}: the folder holding SCENARIOS and a directory dir/;
# {ref}: a reference recording
CASES: list[tuple[str, list[str], str]] = [
    # hil run / demo / sim: flags
    (HIL, [*RUN, "--duration", "-1"], "argument --duration: expected a finite number of seconds"),
    (HIL, [*RUN, "--duration", "nan"], "argument --duration: expected a finite number"),
    (HIL, [*RUN, "--duration", "inf"], "argument --duration"),
    (HIL, [*RUN, "--duration", "1e400"], "argument --duration"),
    (HIL, [*RUN, "--duration", "86401"], "argument --duration: expected a finite number of "
     "seconds > 0 and <= 86400, got '86401'"),
    (HIL, [*RUN, "--duration", ""], "argument --duration: expected a number, got ''"),
    (HIL, [*RUN, "--rate", "0"], "argument --rate: expected a finite rate in Hz > 0"),
    (HIL, [*RUN, "--rt-priority", "-1"], "--rt-priority -1: expected 1..99"),
    (HIL, [*RUN, "--rate", "-5"], "argument --rate"),
    (HIL, [*RUN, "--rate", "nan"], "argument --rate"),
    (HIL, [*RUN, "--rate", "2001"], "argument --rate"),
    (HIL, [*RUN, "--rate", "2000", "--duration", "86400"], "--duration, --rate: expected at most "
     "10000000 control periods"),
    (HIL, [*RUN, "--port", "99999"], "argument --port: expected a port in [0, 65535], got '99999'"),
    (HIL, [*RUN, "--port", "-1"], "argument --port: expected a port in [0, 65535], got '-1'"),
    (HIL, [*RUN, "--port", "80.5"], "argument --port"),
    (HIL, [*RUN, "--namespace", "a b/**"], "argument -n/--namespace: expected chunks"),
    (HIL, [*RUN, "--namespace", ""], "argument -n/--namespace"),
    (HIL, [*RUN, "--mode", "fast"], "argument --mode: invalid choice: 'fast'"),
    (HIL, ["run", "current", "--no-record", "--log-dir", "/proc/nope"], "--log-dir /proc/nope: "
     "cannot create the directory"),
    (HIL, ["run", "current", "--no-record", "--log-dir", "{d}/ok.toml"], "--log-dir {d}/ok.toml: "
     "expected a directory, got a file"),
    (HIL, ["run", "current", "--log-dir", "{d}/logs", "--record", "/proc/x.mcap"],
     "--record /proc/x.mcap: folder /proc: cannot write into the directory"),
    (HIL, ["run", "current", "--log-dir", "{d}/logs", "--record", "/proc/nope"],
     "--record /proc/nope: cannot create the directory"),
    (HIL, [*RUN, "--secure", "{d}/dir"], "--secure {d}/dir: CA certificate"),
    (HIL, ["demo", "--port", "65536", "--no-record"], "argument --port"),
    (HIL, ["sim", "current", "--duration", "0"], "argument --duration"),
    (HIL, ["campaign", "random_goals", "--workers", "0"], "argument --workers: expected a number "
     "of workers in [1, 1024], got '0'"),
    (HIL, ["campaign", "random_goals", "--runs", "-1"], "argument --runs"),
    (HIL, ["campaign", "random_goals", "--scheduler", "127.0.0.1:8786"], "--scheduler: expected "
     "tcp://HOST:PORT, got '127.0.0.1:8786'"),
    (HIL, ["campaign"], "give a campaign file, or --rerun RESULTS ROW (not both)"),
    (HIL, ["campaign", "{d}/nope.toml"], "{d}/nope.toml: campaign file not found (built-in "
     "campaigns: mismatch, random_goals)"),
    (HIL, ["campaign", "--rerun", "{d}/ok.toml", "0"], "{d}/ok.toml: not a Parquet file"),
    (HIL, ["campaign", "random_goals", "--out", "/proc/nope"], "--out /proc/nope: cannot create "
     "the directory"),
    (HIL, ["sim", "{d}/huge_duration.toml"], "{d}/huge_duration.toml: duration: expected at most "
     "86400 s (24 h), got 1000000000.0"),
    # hil run: scenario files
    (HIL, ["run", "{d}/unknown_key.toml", "--no-record"], "{d}/unknown_key.toml: durration: "
     "unknown key"),
    (HIL, ["run", "{d}/unknown_pose_key.toml", "--no-record"], "setpoints[0].rpy: unknown key"),
    (HIL, ["run", "{d}/unknown_criteria.toml", "--no-record"], "criteria.position: unknown key"),
    (HIL, ["run", "{d}/huge_duration.toml", "--no-record"], "{d}/huge_duration.toml: duration: "
     "expected at most 86400 s"),
    (HIL, ["run", "{d}/many_steps.toml", "--no-record"], "{d}/many_steps.toml: duration: expected "
     "at most 10000000 control periods"),
    (HIL, ["run", "{d}/ok.toml", "--no-record", "--rate", "1000", "--duration", "86400",
           "--log-dir", "{d}/logs"], "--duration, --rate: expected at most"),
    (HIL, ["run", "{d}/huge_angle.toml", "--no-record"], "{d}/huge_angle.toml: setpoints[0]."
     "rpy_deg: expected each within +-360 deg, got [0, 1e+308, 0]"),
    (HIL, ["run", "{d}/far_away.toml", "--no-record"], "initial.position: expected a length of at "
     "most 10000 m"),
    (HIL, ["run", "{d}/fast.toml", "--no-record"], "initial.nu: expected |angular velocity|"),
    (HIL, ["run", "{d}/slash_name.toml", "--no-record"], "{d}/slash_name.toml: name: expected"),
    (HIL, ["run", "{d}/not_toml.toml", "--no-record"], "{d}/not_toml.toml: not valid TOML"),
    (HIL, ["run", "{d}/setpoints_number.toml", "--no-record"], "setpoints: expected at least one"),
    (HIL, ["run", "{d}/setpoint_not_table.toml", "--no-record"], "setpoints[0]: expected a table"),
    (HIL, ["run", "{d}/no_vehicle.toml", "--no-record", "--log-dir", "{d}/logs"],
     "{d}/nope.toml: vehicle file not found"),
    (HIL, ["run", "{d}/missing.toml", "--no-record"], "{d}/missing.toml: scenario file not found"),
    (HIL, ["run", "{d}/dir", "--no-record"], "{d}/dir: expected a scenario file, got a directory"),
    (HIL, ["run", "", "--no-record"], "argument scenario: expected a name or a path, got ''"),
    # hil setpoint
    (HIL, ["setpoint", "nan", "0", "0", "0", "0", "0"], "argument x: expected a finite position "
     "in m >= -10000 and <= 10000, got 'nan'"),
    (HIL, ["setpoint", "0", "0", "inf", "0", "0", "0"], "argument z: expected a finite position"),
    (HIL, ["setpoint", "0", "1e308", "0", "0", "0", "0"], "argument y: expected a finite position"),
    (HIL, ["setpoint", "0", "0", "0", "0", "1e308", "0"], "argument pitch: expected a finite angle "
     "in deg >= -360 and <= 360"),
    (HIL, ["setpoint", "0", "0", "0", "0", "0", "nan"], "argument yaw"),
    (HIL, [*SETPOINT[:7], "--wait", "-1"], "argument --wait"),
    (HIL, [*SETPOINT[:7], "--wait", "1e300"], "argument --wait"),
    (HIL, [*SETPOINT, "--namespace", "x/*"], "argument -n/--namespace"),
    (HIL, [*SETPOINT, "--connect", "garbage"], "argument -e/--connect: expected an endpoint"),
    (HIL, [*SETPOINT, "--connect", "tcp/127.0.0.1:99999"], "argument -e/--connect"),
    (HIL, [*SETPOINT, "--listen", "tcp/:7447"], "argument -l/--listen"),
    (HIL, [*SETPOINT, "--lease-ms", "0"], "argument --lease-ms"),
    (HIL, [*SETPOINT, "--lease-ms", "nan"], "argument --lease-ms"),
    (HIL, [*SETPOINT, "--zenoh-config", "{d}/missing.json5"], "--zenoh-config {d}/missing.json5: "
     "not found"),
    (HIL, [*SETPOINT, "--zenoh-config", "{d}/dir"], "--zenoh-config {d}/dir: expected a file"),
    (HIL, [*SETPOINT, "--zenoh-config", "{d}/ok.toml"], "--zenoh-config {d}/ok.toml: not a valid "
     "Zenoh config"),
    (HIL, [*SETPOINT, "--secure", "{d}/dir"], "--secure {d}/dir: CA certificate"),
    (HIL, [*SETPOINT, "--secure", "{d}/dir", "--identity", "a b"], "--identity: expected"),
    # hil router, record, replay, report, play
    (HIL, ["router", "--listen", "garbage"], "argument -l/--listen"),
    (HIL, ["router", "--lease-ms", "-1"], "argument --lease-ms"),
    (HIL, ["router", "--block-timeout-ms", "0"], "argument --block-timeout-ms"),
    (HIL, ["router", "--zenoh-config", "{d}/missing.json5"], "--zenoh-config {d}/missing.json5"),
    (HIL, ["record", "--flush-interval", "nan"], "argument --flush-interval"),
    (HIL, ["record", "--flush-interval", "0"], "argument --flush-interval"),
    (HIL, ["record", "--chunk-size", "10"], "argument --chunk-size"),
    (HIL, ["record", "--drain-timeout", "inf"], "argument --drain-timeout"),
    (HIL, ["record", "--nice", "-3"], "argument --nice"),
    (HIL, ["record", "--receive-nice", "99"], "argument --receive-nice"),
    (HIL, ["record", "--label", "a/b"], "argument --label"),
    (HIL, ["record", "--rate", "0"], "argument --rate"),
    (HIL, ["record", "--controller-rate", "nan"], "argument --controller-rate"),
    (HIL, ["record", "-n", "a b"], "argument -n/--namespace"),
    (HIL, ["record", "--meta", "novalue"], "--meta: expected KEY=VALUE"),
    (HIL, ["record", "--scenario", "{d}/unknown_key.toml"], "{d}/unknown_key.toml: durration"),
    (HIL, ["record", "-o", "{d}/dir"], "cannot write the recording {d}/dir"),
    (HIL, ["replay", "{d}/missing.mcap"], "{d}/missing.mcap"),
    (HIL, ["replay", "{d}/ok.toml"], "{d}/ok.toml: cannot be read"),
    (HIL, ["replay", "{d}/dir"], "{d}/dir"),
    (HIL, ["replay", "{d}/ok.toml", "--tolerance", "nan"], "argument --tolerance"),
    (HIL, ["replay", "{d}/ok.toml", "--tolerance", "-1"], "argument --tolerance"),
    (HIL, ["report", "{d}/missing.mcap"], "{d}/missing.mcap"),
    (HIL, ["report", "{d}/ok.toml"], "not an MCAP file"),
    (HIL, ["report", "{ref}", "--png", "/proc/x.png"], "--png /proc/x.png: folder /proc: cannot "
     "write into the directory"),
    (HIL, ["replay", "{ref}", "--config", "{d}/dir"], "{d}/dir: expected a controller config "
     "file, got a directory"),
    (HIL, ["play", "{d}/missing.mcap"], "{d}/missing.mcap"),
    (HIL, ["play", "{d}/ok.toml", "--rate", "nan"], "--rate: expected a speed factor > 0"),
    (HIL, ["play", "{d}/ok.toml", "--rate", "0"], "--rate: expected a speed factor > 0"),
    (HIL, ["play", "{d}/ok.toml", "--linger", "inf"], "--linger: expected seconds >= 0"),
    (HIL, ["play", "{d}/ok.toml", "--wait-subscribers", "-1"], "--wait-subscribers"),
    (HIL, ["play", "{d}/ok.toml", "--wait-timeout", "nan"], "argument --wait-timeout"),
    (HIL, ["play", "{d}/ok.toml", "-n", "**"], "argument --namespace/-n"),
    (HIL, ["scenarios", "--what"], "unrecognized arguments: --what"),
    (HIL, [], "the following arguments are required: COMMAND"),
    # plant-service
    (PLANT, ["--wrench-timeout", "nan"], "argument --wrench-timeout: expected a finite number"),
    (PLANT, ["--wrench-timeout", "0"], "argument --wrench-timeout"),
    (PLANT, ["--wrench-timeout", "1e300"], "argument --wrench-timeout"),
    (PLANT, ["--steps", "-1"], "argument --steps: expected a number of periods (or none) >= 0"),
    (PLANT, ["--steps", "1.5"], "argument --steps"),
    (PLANT, ["--steps", "none", "--rate", "0"], "argument --rate"),
    (PLANT, ["--rate", "inf"], "argument --rate"),
    (PLANT, ["--plant-step", "0.1"], "argument --plant-step"),
    (PLANT, ["--plant-step", "nan"], "argument --plant-step"),
    (PLANT, ["--scenario", ""], "argument --scenario"),
    (PLANT, ["--scenario", "{d}/unknown_key.toml"], "{d}/unknown_key.toml: durration: unknown"),
    (PLANT, ["--scenario", "{d}/huge_angle.toml"], "{d}/huge_angle.toml: setpoints[0].rpy_deg"),
    (PLANT, ["--vehicle", "{d}/dir"], "{d}/dir: expected a vehicle file, got a directory"),
    (PLANT, ["--vehicle", "{d}/ok.toml"], "{d}/ok.toml: duration: unknown key"),
    (PLANT, ["--vehicle", "{d}/typo_vehicle.toml"], "{d}/typo_vehicle.toml: [rigid_body] mass: "
     "unknown key"),
    (PLANT, ["--summary", "/proc/nope/s.json"], "--summary /proc/nope/s.json"),
    (PLANT, ["--summary", "{d}/dir"], "--summary {d}/dir: expected a file, got a directory"),
    (PLANT, ["-n", "a b"], "argument -n/--namespace"),
    (PLANT, ["--listen", "tcp/127.0.0.1:65536"], "argument -l/--listen"),
    (PLANT, ["--zenoh-config", "{d}/not_toml.toml"], "--zenoh-config {d}/not_toml.toml: not a "
     "valid Zenoh config"),
    (PLANT, ["--secure", "{d}/dir"], "--secure {d}/dir"),
    (PLANT, ["--rt-priority", "100"], "--rt-priority 100: expected 1..99"),
    (PLANT, ["--cpus", "0-"], "argument --cpus: expected a CPU list"),
    # dp-service
    (DP, ["--rate", "0"], "argument --rate"),
    (DP, ["--rate", "1e9"], "argument --rate"),
    (DP, ["--status-rate", "nan"], "argument --status-rate"),
    (DP, ["--status-rate", "-1"], "argument --status-rate"),
    (DP, ["--config", "{d}/missing.toml"], "{d}/missing.toml: controller config file not found"),
    (DP, ["--config", "{d}/dir"], "{d}/dir: expected a controller config file, got a directory"),
    (DP, ["--config", "{d}/not_toml.toml"], "{d}/not_toml.toml: not valid TOML"),
    (DP, ["--config", ""], "argument --config"),
    (DP, ["--scenario", "{d}/huge_angle.toml"], "{d}/huge_angle.toml: setpoints[0].rpy_deg"),
    (DP, ["-n", "x/**"], "argument -n/--namespace"),
    (DP, ["--connect", "tcp/host"], "argument -e/--connect"),
    (DP, ["--rt-priority", "0"], "--rt-priority 0: expected 1..99"),
    (DP, ["--cpus", "4096"], "--cpus 4096: this process may use CPUs"),
    # mavlink-bridge: its config file validates the overrides, naming flag and field
    (BRIDGE, ["--rate", "nan"], "--rate (overriding"),
    (BRIDGE, ["--wrench-timeout", "-1"], "--wrench-timeout (overriding"),
    (BRIDGE, ["--voltage", "inf"], "--voltage (overriding"),
    (BRIDGE, ["--joystick-gain", "nan"], "--joystick-gain (overriding"),
    (BRIDGE, ["--state-rate", "0"], "--state-rate (overriding"),
    (BRIDGE, ["--system-id", "0"], "argument --system-id"),
    (BRIDGE, ["--system-id", "256"], "argument --system-id"),
    (BRIDGE, ["--connection", ""], "argument --connection"),
    (BRIDGE, ["--connection", "udpin:0.0.0.0:0"], "--connection (overriding"),
    (BRIDGE, ["--output-mode", "x"], "argument --output-mode"),
    (BRIDGE, ["--config", "{d}/missing.toml"], "{d}/missing.toml: bridge config file not found"),
    (BRIDGE, ["--config", "{d}/ok.toml"], "{d}/ok.toml: the top level: unknown key 'duration'"),
    (BRIDGE, ["--summary", "{d}/dir"], "--summary {d}/dir: expected a file"),
    (BRIDGE, ["-n", "a b"], "argument -n/--namespace"),
]  # fmt: skip


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("bad_args")
    for name, text in SCENARIOS.items():
        (d / name).write_text(text)
    (d / "dir").mkdir()
    heavy = vehicle_path("bluerov2_heavy").read_text()
    (d / "typo_vehicle.toml").write_text(heavy.replace("m = 13.5", "mass = 13.5", 1))
    return d


REFERENCE = Path(__file__).parents[2] / "recordings" / "reference" / "current.mcap"


def _fill(argv: list[str], d: Path) -> list[str]:
    return [a.replace("{d}", str(d)).replace("{ref}", str(REFERENCE)) for a in argv]


@pytest.fixture(scope="module")
def results(folder: Path) -> dict[int, dict[str, Any]]:
    """Each case's {"code", "stderr"}, by its index in CASES; one driver process per command, all
    four at once."""
    runs = []
    for module in (HIL, PLANT, DP, BRIDGE):
        idx = [i for i, c in enumerate(CASES) if c[0] == module]
        proc = subprocess.Popen([sys.executable, "-c", DRIVER, module], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                cwd=folder)  # fmt: skip
        runs.append((idx, proc, json.dumps([_fill(CASES[i][1], folder) for i in idx])))
    out: dict[int, dict[str, Any]] = {}
    for idx, proc, argvs in runs:
        stdout, stderr = proc.communicate(argvs, timeout=120)
        assert proc.returncode == 0, stderr
        out.update(zip(idx, json.loads(stdout), strict=True))
    return out


@pytest.mark.parametrize(
    "i", range(len(CASES)), ids=[f"{m.split('.')[0]}:{' '.join(a)}" for m, a, _ in CASES]
)
def test_a_bad_argument_is_refused_in_one_line(i: int, results: dict[int, dict[str, Any]],
                                               folder: Path) -> None:  # fmt: skip
    _, _, needle = CASES[i]
    res = results[i]
    lines = [s for s in res["stderr"].splitlines() if s.strip()]
    assert res["code"] == 2, res["stderr"]
    assert "Traceback" not in res["stderr"]
    assert len(lines) == 1, res["stderr"]
    assert needle.replace("{d}", str(folder)) in lines[0], lines[0]


def _script(name: str, module: str) -> list[str]:
    """The console script as installed (pyproject's [project.scripts]), else ``python -m``."""
    path = Path(sys.executable).parent / name
    return [str(path)] if path.is_file() else [sys.executable, "-m", module]


SCRIPT_CASES = [
    (["hil", "run", "current", "--duration", "-1"], "hil", "argument --duration"),
    (["hil", "setpoint", "nan", "0", "0", "0", "0", "0"], "hil", "argument x"),
    (["plant-service", "--wrench-timeout", "nan"], "plant_service", "argument --wrench-timeout"),
    (["dp-service", "--rate", "0"], "dp_service", "argument --rate"),
    (["mavlink-bridge", "--system-id", "0"], "bridge", "argument --system-id"),
]


def test_each_console_script_refuses_a_bad_flag() -> None:
    procs = [subprocess.Popen([*_script(cmd[0], module), *cmd[1:]], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
             for cmd, module, _ in SCRIPT_CASES]  # fmt: skip
    for p, (cmd, _, needle) in zip(procs, SCRIPT_CASES, strict=True):
        _, stderr = p.communicate(timeout=60)
        assert p.returncode == 2 and "Traceback" not in stderr, (cmd, stderr)
        assert stderr.count("\n") == 1 and needle in stderr, (cmd, stderr)


@pytest.fixture
def busy_port() -> Iterator[int]:
    """A port something listens on (as a first run or a Zenoh router would)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield int(s.getsockname()[1])


def test_hil_run_on_a_port_in_use_is_an_error(busy_port: int, tmp_path: Path) -> None:
    res = subprocess.run([sys.executable, "-m", "hil", "run", "current", "--port", str(busy_port),
                          "--no-record", "--log-dir", str(tmp_path)],
                         capture_output=True, text=True, timeout=60, check=False)  # fmt: skip
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    assert (f"--port {busy_port}: in use on 127.0.0.1 (another run or Zenoh router?); stop it, "
            "give another port, or --port 0 for any free one") in res.stderr  # fmt: skip
    assert not list(tmp_path.iterdir())  # refused before any service or log


def test_a_command_listening_on_a_port_in_use_exits_2(busy_port: int) -> None:
    listen = ["--listen", f"tcp/127.0.0.1:{busy_port}"]
    procs = [subprocess.Popen([sys.executable, "-m", *cmd, *listen], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
             for cmd in (["plant_service", "--no-wait"], ["hil", "router"],
                         ["hil", "setpoint", "0", "0", "0", "0", "0", "0"])]  # fmt: skip
    for p in procs:
        _, stderr = p.communicate(timeout=60)
        assert p.returncode == 2 and "Traceback" not in stderr, stderr
        assert (f"cannot open the Zenoh session (listening on ['tcp/127.0.0.1:{busy_port}']): "
                in stderr and "Address already in use" in stderr), stderr  # fmt: skip


@pytest.mark.integration
def test_dp_service_rejects_and_counts_a_setpoint_in_the_body_frame(
    spawn: Any, net: Any, session: Any, alive: Any, inbox: Any
) -> None:
    status = inbox(net.keys.controller_status, ControllerStatus.from_bytes)
    wrenches = inbox(net.keys.wrench, Wrench.from_bytes)
    svc = spawn("dp_service", *net.service_args(), "--status-rate", "0")
    alive.wait("controller")
    here = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    state = session.declare_publisher(net.keys.state)
    state.put(VehicleState(stamp_ns=0, eta=here, nu=[0.0] * 6).to_bytes())
    wrenches.next()
    session.put(net.keys.setpoint, Setpoint(stamp_ns=0, eta_d=[5.0, 0, 0, 1, 0, 0, 0],
                                            frame_id="base_link_frd").to_bytes())  # fmt: skip
    # setpoints and states reach dp-service through different subscribers, in any order: step
    # until a status counts the rejection
    for k in range(1, 200):
        state.put(VehicleState(stamp_ns=k * 10_000_000, eta=here, nu=[0.0] * 6).to_bytes())
        _, st = status.wait_for(lambda m, k=k: m.steps == k + 1)
        if st.rejected_total:
            break
    assert dict(zip(st.reject_reasons, st.reject_counts, strict=True)) == {"bad_value": 1}
    assert np.abs(st.z1[:3]).max() < 1e-12  # still holding where it started, not 5 m ahead
    svc.signal(signal.SIGTERM)
    assert svc.wait() == 0
    assert "rejected setpoint: geometry_msgs/msg/PoseStamped: header.frame_id: expected 'ned'" \
        in svc.log()  # fmt: skip


def test_the_table_covers_every_command_of_the_issue() -> None:
    hil_commands = {argv[0] for m, argv, _ in CASES if m == HIL and argv}
    assert {"run", "demo", "sim", "setpoint", "router", "record", "replay", "report", "play",
            "scenarios", "campaign"} <= hil_commands  # fmt: skip
    assert {m for m, _, _ in CASES} == {HIL, PLANT, DP, BRIDGE}
