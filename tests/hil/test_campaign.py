"""hil campaign: the file format, determinism over workers, a killed worker, Ctrl-C, --rerun.

The runs are tiny (1.5 s simulated at 50 Hz) so that a campaign of a few runs costs about as
much as starting its workers.
"""

from __future__ import annotations

import io
import math
import os
import re
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest
from support import deadline

from hil.__main__ import main
from hil.campaign import builtin_campaigns, load_campaign
from hil.campaign_results import RunSettings, load_results, write_failures, write_table
from hil.campaign_run import LocalPool, run_campaign
from interfaces.errors import ConfigError

BASE = """\
name = "tiny"
duration = 1.5
rate_hz = 50.0
vehicle = "bluerov2_heavy"

[initial]
position = [0.0, 0.0, 0.0]

[[setpoints]]
t = 0.0
position = [0.0, 0.0, 0.0]
rpy_deg = [0.0, 0.0, 0.0]
"""

CAMPAIGN = """\
name = "tiny_campaign"
scenario = "tiny.toml"
runs = 8
seed = 7

[criteria]
position_m = 0.2
attitude_deg = 5.0
time_limit_s = 1.2

[vary]
"setpoints.0.position" = { uniform = [[-0.5, 0.5], [-0.5, 0.5], [0.0, 0.5]] }
"setpoints.0.rpy_deg" = { uniform = [[-10.0, 10.0], [-30.0, 30.0], [-180.0, 180.0]] }
current = { speed = [0.0, 0.2], direction_deg = [0.0, 360.0] }

[plant_scale]
mass = [0.8, 1.2]
linear_damping = [[0.8, 1.2], [0.8, 1.2], [0.8, 1.2], [0.8, 1.2], [0.8, 1.2], [0.8, 1.2]]
"""


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("campaign")
    (d / "tiny.toml").write_text(BASE)
    (d / "tiny_campaign.toml").write_text(CAMPAIGN)
    return d


@pytest.fixture(scope="module")
def reference(folder: Path) -> list[dict[str, Any]]:
    """The campaign's rows, run in this process."""
    out = run_campaign(load_campaign(folder / "tiny_campaign.toml"), workers=1)
    return sorted(out.rows, key=lambda r: r["run"])


def _comparable(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Every column but the wall time, NaN made comparable."""
    out = []
    for r in sorted(rows, key=lambda r: r["run"]):
        out.append({k: ("nan" if isinstance(v, float) and math.isnan(v) else v)
                    for k, v in r.items() if k != "wall_s"})  # fmt: skip
    return out


def test_reference_campaign_is_a_real_mix(reference: list[dict[str, Any]]) -> None:
    assert len(reference) == 8
    assert [r["run"] for r in reference] == list(range(8))
    assert all(r["error"] == "" for r in reference)
    passed = sum(r["pass"] for r in reference)
    assert 0 < passed < 8, "the tiny campaign should have both passes and failures"
    for r in reference:
        assert 0.8 <= r["draw.plant_scale.mass"] <= 1.2
        assert math.isclose(
            r["current_speed_m_s"], math.hypot(r["draw.current.0"], r["draw.current.1"])
        )
        assert r["draw.current.2"] == 0.0
        settled = (r["position_settling_s"], r["attitude_settling_s"])
        assert r["pass"] == all(not math.isnan(s) and s <= 1.2 for s in settled)


def test_draws_depend_only_on_seed_run_and_field(folder: Path) -> None:
    camp = load_campaign(folder / "tiny_campaign.toml")
    more = folder / "more.toml"
    more.write_text(
        CAMPAIGN.replace(
            "[vary]",
            '[vary]\n"initial.rpy_deg" = { uniform = [[-5.0, 5.0], [-5.0, 5.0], [-5.0, 5.0]] }',
        )
    )
    other = load_campaign(more)
    # a field the base scenario leaves at its default, and a table field named like a kind
    extra = folder / "extra.toml"
    extra.write_text(
        CAMPAIGN.replace(
            "[vary]",
            "[vary]\nwrench_timeout = { uniform = [0.05, "
            "0.2] }\ninitial.speed = { uniform = [0.0, 1.0] }",
        )
    )
    with pytest.raises(ConfigError, match=r"initial.speed: unknown key"):
        load_campaign(extra)
    extra.write_text(
        CAMPAIGN.replace("[vary]", "[vary]\nwrench_timeout = { uniform = [0.05, 0.2] }")
    )
    drawn = load_campaign(extra)
    timeouts = {drawn.scenario_of(drawn.draw(r)).wrench_timeout for r in range(4)}
    assert len(timeouts) == 4 and all(0.05 <= t <= 0.2 for t in timeouts)
    for run in (0, 5):
        a, b = camp.draw(run).values, other.draw(run).values
        assert set(b) - set(a) == {"initial.rpy_deg"}
        assert all(a[k] == b[k] for k in a)
    assert camp.draw(0).values != camp.draw(1).values
    assert load_campaign(more, seed=8).draw(0).values["current"] != b["current"]


@pytest.mark.parametrize("workers", [2, 3])
def test_same_table_whatever_the_workers(folder: Path, reference: list[dict[str, Any]],
                                         workers: int, tmp_path: Path) -> None:  # fmt: skip
    camp = load_campaign(folder / "tiny_campaign.toml")
    out = run_campaign(camp, workers=workers)
    assert not out.worker_deaths and not out.interrupted
    assert _comparable(out.rows) == _comparable(reference)
    # and the Parquet table holds those values exactly
    write_table(camp, out.rows, tmp_path / "r.parquet", RunSettings())
    assert _comparable(pq.read_table(tmp_path / "r.parquet").to_pylist()) == _comparable(reference)


def test_a_killed_worker_is_reported_and_its_run_done_again(
        folder: Path, reference: list[dict[str, Any]]) -> None:  # fmt: skip
    camp = load_campaign(folder / "tiny_campaign.toml")
    killed: list[tuple[int, int]] = []

    def kill_when_busy(pool: LocalPool) -> None:
        def watch() -> None:
            end = time.monotonic() + deadline(30.0)
            while time.monotonic() < end:
                for w in pool.workers:
                    task = w.task
                    if task is not None:
                        os.kill(w.proc.pid, signal.SIGKILL)
                        killed.append((w.proc.pid, task.run))
                        return
                time.sleep(0.001)

        threading.Thread(target=watch, daemon=True).start()

    out = run_campaign(camp, workers=2, on_pool=kill_when_busy)
    assert len(killed) == 1
    pid, run = killed[0]
    assert len(out.worker_deaths) == 1
    assert (
        f"worker {pid} died (signal 9) during run {run}: running it again" in (out.worker_deaths[0])
    )
    assert _comparable(out.rows) == _comparable(reference)


def test_rerun_reproduces_a_row_and_sees_a_changed_one(
        folder: Path, tmp_path: Path, reference: list[dict[str, Any]],
        capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    camp = load_campaign(folder / "tiny_campaign.toml")
    table = tmp_path / "results.parquet"
    write_table(camp, reference, table, RunSettings())
    assert main(["campaign", "--rerun", str(table), "5"]) == 0
    assert "run 5 reproduces the table's row exactly" in capsys.readouterr().out
    # the same table with one value changed: the rerun says which
    tampered = [dict(r) for r in reference]
    tampered[5]["final_position_error_m"] += 1e-12
    write_table(camp, tampered, table, RunSettings())
    assert main(["campaign", "--rerun", str(table), "5"]) == 1
    out = capsys.readouterr()
    assert "final_position_error_m" in out.err and "DIFFERENT" in out.out
    # a campaign is rebuilt from the table alone: the files it came from may be gone
    loaded, _, rows = load_results(table)
    assert loaded.draw(3).values == camp.draw(3).values and len(rows) == 8
    assert main(["campaign", "--rerun", str(table), "8"]) == 2
    assert "expected a run index of the table (0..7, 8 rows)" in capsys.readouterr().err


class _CtrlCAfterFirstRun(io.StringIO):
    """stderr that sends this process SIGINT when the first progress line comes: a real Ctrl-C
    at a real moment of the campaign (the workers ignore SIGINT; the launcher handles it)."""

    def write(self, s: str) -> int:
        if "[1/400]" in s:
            os.kill(os.getpid(), signal.SIGINT)
        return super().write(s)


def test_cli_writes_table_figure_failures_and_stops_cleanly_on_ctrl_c(
        folder: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    out = tmp_path / "out"
    err = _CtrlCAfterFirstRun()
    monkeypatch.setattr(sys, "stderr", err)
    code = main(["campaign", str(folder / "tiny_campaign.toml"), "--runs", "400", "--workers",
                 "2", "-o", str(out)])  # fmt: skip
    stderr, stdout = err.getvalue(), capsys.readouterr().out
    assert code == 130, stderr
    # the runs in flight when it is seen, or none: both may have finished by then
    assert re.search(r"Ctrl-C: no new runs(; waiting for the [12] in flight| \(none in flight\))",
                     stderr), stderr  # fmt: skip
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert 1 <= len(rows) < 400
    assert f"interrupted: {len(rows)} of 400 runs finished and are kept" in stderr
    assert (out / "distributions.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    failed = [r["run"] for r in rows if not r["pass"]]
    written = sorted(p.name for p in (out / "failures").glob("run-??????.toml")) if failed else []
    assert written == [f"run-{r:06d}.toml" for r in sorted(failed)]
    if failed:  # a failed run's scenario file is a scenario hil sim takes
        from physics.scenario import load_scenario

        sc = load_scenario(out / "failures" / written[0])
        assert sc.duration == 1.5 and sc.position_tol_m == 0.2
    assert f"{len(rows) - len(failed)} of {len(rows)} runs passed" in stdout
    assert f"results: {out / 'results.parquet'}" in stdout


class _CtrlCs(io.StringIO):
    """stderr that sends this process ``n`` SIGINTs when the first progress line comes."""

    def __init__(self, n: int) -> None:
        super().__init__()
        self.n = n

    def write(self, s: str) -> int:
        if "[1/400]" in s:
            for _ in range(self.n):
                os.kill(os.getpid(), signal.SIGINT)
        return super().write(s)


@pytest.mark.parametrize(("workers", "signals", "note"), [
    ("1", 1, "Ctrl-C: no new runs\n"),  # in this process: the next run does not start
    ("2", 2, None),  # twice: the run in flight is stopped too
])  # fmt: skip
def test_ctrl_c_between_runs_or_twice_keeps_exactly_the_finished_run(
        folder: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, workers: str,
        signals: int, note: str | None, capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    out = tmp_path / "out"
    err = _CtrlCs(signals)
    monkeypatch.setattr(sys, "stderr", err)
    code = main(["campaign", str(folder / "tiny_campaign.toml"), "--runs", "400", "--workers",
                 workers, "-o", str(out)])  # fmt: skip
    stderr = err.getvalue()
    capsys.readouterr()
    assert code == 130, stderr
    if note is not None:
        assert note in stderr
    assert len(pq.read_table(out / "results.parquet").to_pylist()) == 1
    assert "interrupted: 1 of 400 runs finished and are kept" in stderr


BAD = [
    ("runs = 8", "runs = 0", "runs: expected an integer in [1, 1000000], got 0"),
    ("seed = 7", "seed = 7\nworkers = 3", "workers: unknown key"),
    ("[criteria]", "[criteria]\nband = 1", "criteria.band: unknown key"),
    ("time_limit_s = 1.2", "time_limit_s = -1", "criteria.time_limit_s: expected a number"),
    (
        "[0.0, 0.5]]",
        "[0.5, 0.0]]",
        "vary.setpoints.0.position.uniform[2]: expected a number or "
        "[lo, hi] with finite lo <= hi, got [0.5, 0.0]",
    ),
    (
        "[-30.0, 30.0]",
        "[-30.0, 400.0]",
        "vary: a value at the end of a range gives an invalid scenario: ",
    ),
    (
        '"setpoints.0.position"',
        '"setpoints.3.position"',
        "vary.setpoints.3.position: setpoints.3: the base scenario has no item 3 (it has 1)",
    ),
    ("current = { speed", "current = { sped = 1, speed", "vary.current.sped: unknown key"),
    ("mass = [0.8, 1.2]", "mass = [0.0, 1.2]", "plant_scale.mass: expected factors in (0, 10]"),
    ("mass = [0.8, 1.2]", "volume = [0.8, 1.2]", "plant_scale.volume: unknown key"),
    ('scenario = "tiny.toml"', 'scenario = "nowhere.toml"', "scenario file not found"),
    ('scenario = "tiny.toml"', 'scenario = "tiny.toml"\nconfig = "no-gains.toml"', "no-gains.toml"),
    ("[vary]", "[vary]\nrate_hz = 5", "vary.rate_hz: expected a distribution"),
    (
        "[vary]",
        '[vary]\n"initial.nu" = { uniform = [1, 2] }',
        "initial.nu: expected a list of 6 finite numbers, got 1.0",
    ),
]


@pytest.mark.parametrize(("old", "new", "expected"), BAD)
def test_bad_campaign_files_are_refused_naming_file_and_field(
        folder: Path, tmp_path: Path, old: str, new: str, expected: str,
        capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    assert old in CAMPAIGN
    bad = tmp_path / "bad.toml"
    (tmp_path / "tiny.toml").write_text(BASE)
    bad.write_text(CAMPAIGN.replace(old, new, 1))
    with pytest.raises(ConfigError) as e:
        load_campaign(bad)
    assert expected in str(e.value)
    assert main(["campaign", str(bad), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and expected in err and "Traceback" not in err
    assert not (tmp_path / "out" / "results.parquet").exists()


@pytest.mark.parametrize("name", ["random_goals", "mismatch"])
def test_builtin_campaigns_load_and_draw_what_they_say(name: str) -> None:
    assert name in builtin_campaigns()
    camp = load_campaign(name)
    assert camp.runs >= 100
    for run in range(20):
        sc = camp.scenario_of(camp.draw(run))
        if name == "random_goals":
            import numpy as np

            from physics.quaternion import euler_from_quat

            goal = sc.setpoints[0].eta_d
            assert abs(goal[0]) <= 5 and abs(goal[1]) <= 5 and 0.5 <= goal[2] <= 3
            roll, pitch, _ = (math.degrees(a) for a in euler_from_quat(goal[3:]))
            assert abs(roll) <= 45 + 1e-9 and abs(pitch) <= 90 + 1e-9
            assert math.isclose(float(np.linalg.norm(sc.current)), 0.2)
            assert sc.vehicle == "bluerov2_heavy_wu2018"
    if name == "mismatch":
        scales = [camp.draw(r).plant_scale for r in range(20)]
        assert all(0.8 <= f <= 1.2 for s in scales for v in s.values() for f in v)
        assert {camp.draw(r).values["vehicle"] for r in range(20)} == {
            "bluerov2_heavy",
            "bluerov2_heavy_wu2018",
        }


@pytest.mark.integration
def test_separate_processes_give_the_in_process_row_and_record_failures(
        folder: Path, tmp_path: Path, reference: list[dict[str, Any]],
        capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    camp = load_campaign(folder / "tiny_campaign.toml")
    run = next(r["run"] for r in reference if not r["pass"])
    out = run_campaign(camp, workers=1, separate_processes=True, record_failures=True, runs=[run])
    (row,) = out.rows
    assert row["error"] == ""
    # lockstep over Zenoh is the in-process loop, state for state; its times come from integer
    # ns stamps rather than k dt (the last bit of a settling time may differ), and the
    # saturation time is the in-process loop's own figure
    times = ("position_settling_s", "attitude_settling_s")
    want, got = _comparable([reference[run]])[0], _comparable([row])[0]
    for k in times:
        g, w = got.pop(k), want.pop(k)
        assert g == w if "nan" in (g, w) else g == pytest.approx(w, rel=1e-12, abs=1e-12)
    for d in (want, got):
        d.pop("saturation_s")
        d.pop("_mcap", None)
    assert got == want
    assert got["pass"] is False
    written = write_failures(camp, [row], tmp_path / "failures")
    mcap = tmp_path / "failures" / f"run-{run:06d}.mcap"
    assert mcap in written
    capsys.readouterr()
    assert main(["replay", str(mcap)]) == 0
    assert "OK: every wrench within 1e-09 relative" in capsys.readouterr().out
    assert main(["report", str(mcap), "--no-png"]) == 0
    assert f"report of {mcap}" in capsys.readouterr().out
