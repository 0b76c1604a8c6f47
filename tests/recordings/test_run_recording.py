"""``hil run`` records every run: nothing lost, metadata enough to replay, failures reported."""

from __future__ import annotations

import dataclasses
import os
import re
import resource
import subprocess
import sys
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.run import RunFailed, RunOptions, run_scenario
from physics.scenario import load_scenario
from recordings.recording import load_recording
from recordings.replay import replay
from recordings.report import compute_report

pytestmark = pytest.mark.integration

PERIOD_NS = 10_000_000


def _opts(tmp_path: Path, recording: Path | None) -> RunOptions:
    return RunOptions(
        port=0,
        namespace=f"test/t{uuid.uuid4().hex[:10]}",
        log_dir=tmp_path / "logs",
        recording=recording,
    )


def test_a_lockstep_run_of_n_steps_records_exactly_what_was_published(
    tmp_path: Path, read_mcap: Any, read_node: Any, read_rosbags: Any
) -> None:
    sc = dataclasses.replace(load_scenario("schedule"), duration=3.0)  # N = 300 steps
    n = sc.steps
    res = run_scenario(sc, _opts(tmp_path, tmp_path / "run.mcap"))
    assert res.recording == tmp_path / "run.mcap" and res.recorder_error is None
    ps = res.plant_summary
    published_states = ps["steps"] + ps["resends"]  # the plant sends states 0..N, plus re-sends
    assert ps["steps"] == n + 1

    d = read_mcap(res.recording)
    assert d.complete
    ns = "/" + _ns(d)
    states = d.on(ns + "/state")
    wrenches = d.on(ns + "/wrench")
    assert len(states) == published_states
    # on simulated time: the log time is the stamp, the publish time the wall receive time
    state_stamps = [log for log, _, _ in states]
    assert sorted(set(state_stamps)) == [k * PERIOD_NS for k in range(n + 1)]
    assert [log for log, _, _ in states] == [_stamp_ns(m.header.stamp) for _, _, m in states]
    assert all(pub > 1_600_000_000 * 10**9 for _, pub, _ in states)  # wall clock, UTC epoch
    assert [_stamp_ns(m.clock) for _, _, m in d.on("/clock")] == state_stamps
    assert [log for log, _, _ in d.on("/clock")] == state_stamps
    # dp-service answers every state, the last one too, and the recorder waits for it
    wrench_stamps = [log for log, _, _ in wrenches]
    assert sorted(wrench_stamps) == sorted(state_stamps)
    # rosbags reads it all, on the same times; /clock is rosgraph_msgs/Clock
    rb = read_rosbags(res.recording)
    assert [t for t, _ in rb.on(ns + "/state")] == state_stamps
    assert rb.types["/clock"] == "rosgraph_msgs/msg/Clock"
    assert d.metadata["run"]["log_time_clock"].startswith("simulated time")
    # the plant applied N wrenches (state N is the last; it is not integrated further); it
    # publishes the applied one only where it differs from the command (clipped)
    assert ps["wrenches"] in (n, n + 1)  # the answer to state N may come before it stops
    assert len(d.on(ns + "/plant/applied_wrench")) <= n
    # the states as the launcher saw them are the recorded ones
    eta = np.array(
        [
            [
                m.pose.pose.position.x,
                m.pose.pose.position.y,
                m.pose.pose.position.z,
                m.pose.pose.orientation.w,
                m.pose.pose.orientation.x,
                m.pose.pose.orientation.y,
                m.pose.pose.orientation.z,
            ]
            for _, _, m in states
        ]
    )
    np.testing.assert_array_equal(eta[: len(res.eta)], res.eta)
    # metadata: the effective scenario (overrides included) and the files it names
    run = d.metadata["run"]
    assert (run["mode"], run["rate_hz"], run["controller_rate_hz"], run["steps"]) == (
        "lockstep",
        "100.0",
        "100.0",
        str(n),
    )
    assert "duration = 3.0" in d.metadata["scenario"]["text"]
    assert d.metadata["plant_vehicle"]["path"].endswith("bluerov2_heavy.toml")
    # enough to replay, bit for bit
    r = replay(res.recording)
    assert r.ok and np.array_equal(r.tau_replay, r.tau_recorded)
    assert len(r.stamps_ns) == n + 1 and r.unmatched == 0
    # and the @mcap/core reader sees the same counts
    lines = read_node(res.recording)
    assert sum(1 for x in lines if x.get("topic") == ns + "/state") == published_states
    assert sum(1 for x in lines if x.get("topic") == ns + "/wrench") == len(wrenches)
    # the report of the run agrees with the launcher's own metrics
    rep = compute_report(load_recording(res.recording))
    m = res.metrics()
    assert rep.axes["x"].final == pytest.approx(res.eta[-1, 0] - 2.0, abs=1e-12)
    final_angle = m.final_attitude_error_deg
    assert rep.final_attitude_deg == pytest.approx(final_angle, abs=1e-6)


def _stamp_ns(t: Any) -> int:
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def _ns(d: Any) -> str:
    return str(d.metadata["run"]["namespace"])


def test_a_recorder_that_cannot_start_is_a_clear_error_of_hil_run(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    sc = dataclasses.replace(load_scenario("pitch90"), duration=0.5)
    with pytest.raises(
        RunFailed, match=r"(?s)recorder exited with code 2 at start.*cannot write the recording"
    ):
        run_scenario(sc, _opts(tmp_path, blocker / "x.mcap"))


def test_a_recording_failing_mid_run_leaves_the_run_going_and_is_reported(tmp_path: Path) -> None:
    limit = 160 * 1024  # every process of the run may write files up to this size

    def small_files() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    env = dict(os.environ, PYTHONUNBUFFERED="1")
    cmd = [
        sys.executable,
        "-m",
        "hil",
        "run",
        "pitch90",
        "--duration",
        "20",
        "--port",
        "0",
        "-n",
        f"test/t{uuid.uuid4().hex[:10]}",
        "--log-dir",
        str(tmp_path / "logs"),
        "--record",
        str(tmp_path / "big.mcap"),
    ]
    res = subprocess.run(
        cmd,
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        preexec_fn=small_files,
        check=False,
    )
    assert res.returncode == 4, res.stdout + res.stderr
    assert (
        "2001 states in" in res.stdout
    )  # the control loop ran to its end (the recording needs about 440 kB)
    assert "recording FAILED: recorder exited with code 1" in res.stderr
    assert "File too large" in res.stderr


def test_hil_run_prints_the_recording_and_report_paths(tmp_path: Path) -> None:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    cmd = [
        sys.executable,
        "-m",
        "hil",
        "run",
        "current",
        "--duration",
        "1",
        "--port",
        "0",
        "-n",
        f"test/t{uuid.uuid4().hex[:10]}",
        "--log-dir",
        str(tmp_path / "logs"),
        "--record",
        str(tmp_path),
    ]
    res = subprocess.run(
        cmd, capture_output=True, text=True, env=env, timeout=120, cwd=tmp_path, check=False
    )
    assert res.returncode in (0, 1), res.stdout + res.stderr
    assert re.search(r"listening on tcp/127\.0\.0\.1:\d+ \(--port 0: a free port\)", res.stderr)
    lines = res.stdout.splitlines()
    rec_line = next(s for s in lines if s.startswith("  recording: "))
    rec = Path(rec_line.split(": ", 1)[1])
    assert rec.parent == tmp_path and rec.name.endswith("-current.mcap") and rec.is_file()
    rep_line = next(s for s in lines if s.startswith("  report: "))
    png = tmp_path / rep_line.split(": ", 1)[1].split(" ", 1)[0]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert load_recording(rec).count(load_recording(rec).keys.state) == 101
