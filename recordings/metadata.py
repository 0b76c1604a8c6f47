"""The MCAP metadata records that make a recording re-runnable, and reading them back.

| record name | keys |
|---|---|
| ``run`` | namespace, mode, rate_hz (plant), controller_rate_hz, scenario_name, duration_s, |
|  | steps, package_version, git_commit, git_dirty, created_utc, log_time_clock, |
|  | publish_time_clock, recorder, |
|  | python, and any ``--meta KEY=VALUE`` |
| ``scenario`` | path, text (the scenario file exactly as the services read it) |
| ``plant_vehicle`` | path, text (the plant's vehicle file) |
| ``controller_config`` | path, text (the controller's config file) |
| ``controller_vehicle`` | path, text (the vehicle file the controller config refers to) |
| ``rosbag2`` | ROS_DISTRO (written by the recorder, as rosbag2 does) |

Every value is a string (MCAP metadata is a string map). A file given to the recorder that it
cannot read is a :class:`RecordingSetupError` at start, never a silently missing record.
"""

from __future__ import annotations

import platform
import subprocess
import time
import tomllib
from dataclasses import dataclass
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Final

from interfaces.errors import ConfigError
from physics.scenario import Scenario, scenario_path
from physics.vehicle import BUILTIN_VEHICLES, vehicle_path

__all__ = [
    "CONTROLLER_CONFIG",
    "CONTROLLER_VEHICLE",
    "PLANT_VEHICLE",
    "RUN",
    "SCENARIO",
    "RecordingSetupError",
    "RunFiles",
    "build_metadata",
    "controller_vehicle_path",
    "git_commit",
    "package_version",
    "receive_times_in_publish_time",
]

RUN: Final = "run"
SCENARIO: Final = "scenario"
PLANT_VEHICLE: Final = "plant_vehicle"
CONTROLLER_CONFIG: Final = "controller_config"
CONTROLLER_VEHICLE: Final = "controller_vehicle"

LOG_TIME_CLOCK: Final = "receive time: Zenoh timestamp on arrival (wall clock, UTC epoch, ns)"
"""What a message's log_time is: the recorder's wall clock when the sample arrived (its Zenoh
session stamps each sample on arrival). Wall time, not monotonic, so the file shows real dates in
Foxglove and lines up with other logs; publish_time is the message's header.stamp (simulated time
in lockstep, the plant's monotonic clock in realtime)."""

LOG_TIME_SIM: Final = "simulated time: the message's header.stamp (else the newest state's), ns"
"""log_time of a lockstep recording (``--sim-time``): tools play it at the run's own pace."""
PUBLISH_TIME_RECEIVE: Final = "receive time: Zenoh timestamp on arrival (wall clock, UTC epoch, ns)"
"""publish_time of a lockstep recording: the receive time that log_time holds otherwise."""
PUBLISH_TIME_STAMP: Final = "the message's header.stamp (else the receive time), ns"
"""publish_time of a recording on receive time."""


def receive_times_in_publish_time(metadata: dict[str, dict[str, str]]) -> bool:
    """True if a recording's receive times are its publish times (a ``--sim-time`` recording);
    False for one whose log times are the receive times (every older recording)."""
    return metadata.get(RUN, {}).get("log_time_clock") == LOG_TIME_SIM


_REPO_ROOT: Final = Path(__file__).resolve().parent.parent


class RecordingSetupError(RuntimeError):
    """The recorder cannot start: an unreadable input file or an unwritable output (says which)."""


@dataclass(frozen=True, slots=True)
class RunFiles:
    """The files a run was configured from (any may be None: recorded when given).

    Attributes:
        scenario: scenario file (or built-in name) the services read.
        plant_vehicle: the plant's vehicle file; default: the scenario's.
        controller_config: the controller config; default: the scenario's.
        controller_vehicle: the vehicle the controller config uses; default: its ``vehicle`` key.
    """

    scenario: str | None = None
    plant_vehicle: str | None = None
    controller_config: str | None = None
    controller_vehicle: str | None = None


def package_version() -> str:
    """The installed dp-hil version, or "unknown"."""
    try:
        return importlib_metadata.version("dp-hil")
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


def git_commit(repo: Path = _REPO_ROOT) -> tuple[str, bool | None]:
    """(HEAD commit, working tree dirty) of ``repo``; ("unknown", None) without git or a repo."""
    try:
        head = subprocess.run(
            ["git", "-C", str(repo), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
        if head.returncode != 0:
            return "unknown", None
        status = subprocess.run(
            ["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.TimeoutExpired):
        return "unknown", None
    dirty = bool(status.stdout.strip()) if status.returncode == 0 else None
    return head.stdout.strip(), dirty


def controller_vehicle_path(config_path: Path) -> Path | None:
    """The vehicle file a controller config refers to (``vehicle`` key), resolved as
    ``ControllerConfig.from_toml`` does: a built-in name, or a path relative to the config."""
    try:
        data = tomllib.loads(config_path.read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return None
    name = data.get("vehicle")
    if not isinstance(name, str) or not name:
        return None
    return vehicle_path(name) if name in BUILTIN_VEHICLES else config_path.parent / name


def _file_record(path: Path, what: str) -> dict[str, str]:
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        why = getattr(e, "strerror", None) or e
        msg = f"{what} {path}: cannot be read for the recording's metadata: {why}"
        raise RecordingSetupError(msg) from None
    return {"path": str(path.resolve()), "text": text}


def build_metadata(
    files: RunFiles,
    *,
    namespace: str,
    mode: str | None = None,
    rate_hz: float | None = None,
    controller_rate_hz: float | None = None,
    extra: dict[str, str] | None = None,
) -> dict[str, dict[str, str]]:
    """The metadata records of a recording (see the module table).

    What is not given is taken from the scenario (plant vehicle, controller config, mode,
    rates, duration), then the controller config (its vehicle).

    Raises:
        RecordingSetupError: a named file is missing or unreadable, or the scenario is invalid.
    """
    from dp_service.configs import controller_config_path

    records: dict[str, dict[str, str]] = {}
    sc: Scenario | None = None
    plant_vehicle = files.plant_vehicle
    controller = files.controller_config
    if files.scenario:
        sp = scenario_path(files.scenario)
        records[SCENARIO] = _file_record(sp, "scenario")
        try:
            sc = Scenario.from_toml(sp)
        except ConfigError as e:
            raise RecordingSetupError(str(e)) from None
        plant_vehicle = plant_vehicle or sc.vehicle
        controller = controller or sc.controller
    if plant_vehicle:
        records[PLANT_VEHICLE] = _file_record(vehicle_path(plant_vehicle), "plant vehicle")
    controller_vehicle = Path(files.controller_vehicle) if files.controller_vehicle else None
    if controller:
        cp = controller_config_path(controller)
        records[CONTROLLER_CONFIG] = _file_record(cp, "controller config")
        controller_vehicle = controller_vehicle or controller_vehicle_path(cp)
    if controller_vehicle is not None:
        records[CONTROLLER_VEHICLE] = _file_record(
            vehicle_path(controller_vehicle), "controller vehicle"
        )
    commit, dirty = git_commit()
    rate = rate_hz if rate_hz is not None else (sc.rate_hz if sc else None)
    run = {
        "namespace": namespace,
        "mode": mode or (sc.mode.value if sc else "unknown"),
        "rate_hz": "unknown" if rate is None else repr(float(rate)),
        "package_version": package_version(),
        "git_commit": commit,
        "git_dirty": "unknown" if dirty is None else str(dirty).lower(),
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "log_time_clock": LOG_TIME_CLOCK,
        "publish_time_clock": PUBLISH_TIME_STAMP,
        "recorder": "recordings.recorder (dp-hil)",
        "python": platform.python_version(),
    }
    ctrl_rate = (
        controller_rate_hz
        if controller_rate_hz is not None
        else (rate_hz if rate_hz is not None else (sc.rate_hz if sc else None))
    )
    run["controller_rate_hz"] = "unknown" if ctrl_rate is None else repr(float(ctrl_rate))
    if sc is not None:
        run["scenario_name"] = sc.name
        run["duration_s"] = repr(sc.duration)
        run["steps"] = str(sc.steps)
    run.update(extra or {})
    records[RUN] = run
    return records
