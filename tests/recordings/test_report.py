"""``hil report``: the metrics of a reference recording, recomputed here from mcap's reader."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.__main__ import main as hil_main
from recordings.recording import load_recording
from recordings.report import compute_report, format_report, plot_report

NS = "/hil/bluerov2"


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product, scalar first (written out here, independent of physics)."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def _settling(t: np.ndarray, e: np.ndarray, band: float) -> float | None:
    above = np.nonzero(np.abs(e) >= band)[0]
    if not len(above):
        return 0.0
    return None if above[-1] == len(e) - 1 else float(t[above[-1] + 1])


def test_pitch90_metrics_match_an_independent_computation(
    reference_files: list[Path], read_mcap: Any
) -> None:
    path = next(p for p in reference_files if p.stem == "pitch90")
    r = compute_report(load_recording(path))
    d = read_mcap(path)
    states = d.on(NS + "/state")
    t = np.array([pub for _, pub, _ in states]) / 1e9
    pos = np.array(
        [
            [m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z]
            for _, _, m in states
        ]
    )
    q = np.array(
        [
            [
                m.pose.pose.orientation.w,
                m.pose.pose.orientation.x,
                m.pose.pose.orientation.y,
                m.pose.pose.orientation.z,
            ]
            for _, _, m in states
        ]
    )
    # the setpoint: origin, pitch 90 deg, from t = 0
    qd_conj = np.array([math.cos(math.pi / 4), 0.0, -math.sin(math.pi / 4), 0.0])
    dq = np.array([_qmul(qd_conj, qk) for qk in q])
    dq[dq[:, 0] < 0] *= -1
    pitch_err = np.degrees(2 * dq[:, 2])
    assert r.t_from == 0.0 and r.scenario_name == "pitch90" and r.mode == "lockstep"
    assert r.duration_s == pytest.approx(30.0)
    assert r.axes["x"].settling_s == pytest.approx(_settling(t, pos[:, 0], 0.01), abs=1e-12)
    assert r.axes["z"].settling_s == pytest.approx(_settling(t, pos[:, 2], 0.01), abs=1e-12)
    assert r.axes["pitch"].settling_s == pytest.approx(_settling(t, pitch_err, 0.5), abs=1e-12)
    assert 1.5 < r.axes["pitch"].settling_s < 4.0 and 5.0 < r.axes["x"].settling_s < 15.0
    assert r.axes["x"].overshoot == pytest.approx(max(0.0, -pos[:, 0].min()), abs=1e-12)
    assert r.axes["x"].overshoot_pct == pytest.approx(100 * r.axes["x"].overshoot / pos[0, 0])
    assert r.axes["x"].rms == pytest.approx(math.sqrt(np.mean(pos[:, 0] ** 2)), rel=1e-12)
    assert r.axes["pitch"].final == pytest.approx(pitch_err[-1], abs=1e-9)
    assert r.axes["pitch"].max_abs == pytest.approx(np.abs(pitch_err).max(), rel=1e-9)
    # level at start: 90 deg off, i.e. 2 sin(45 deg) rad of 2 eps_e
    assert r.axes["pitch"].max_abs == pytest.approx(math.degrees(2 * math.sin(math.pi / 4)))
    assert r.final_attitude_deg < 0.01 and abs(r.axes["x"].final) < 1e-3
    # latency: log time of each wrench minus that of its state
    first_state = {}
    for lt, pub, _ in states:
        first_state.setdefault(pub, lt)
    lat = np.array([(lt - first_state[pub]) / 1e3 for lt, pub, _ in d.on(NS + "/wrench")])
    assert r.latency_pairs == 3001
    assert r.latency_us == pytest.approx(
        (np.percentile(lat, 50), np.percentile(lat, 99), lat.max())
    )
    # estimates and saturation from the status stream
    st = [m for _, _, m in d.on(NS + "/controller/status")]
    th9 = [m.theta_hat[9] for m in st]
    assert r.estimates["theta_hat[9] d_quad_5"] == (th9[0], th9[-1], min(th9), max(th9))
    n_sat = sum(any(m.saturated) for m in st)
    assert r.saturated_s == pytest.approx(n_sat * 0.02, abs=1e-9)
    assert r.counts[NS + "/state"] == r.counts[NS + "/wrench"] == 3001
    assert r.counts["/tf"] == 3002  # each state, and the setpoint frame once
    assert r.rejected_total == 0 and r.undecodable == {} and r.complete
    text = format_report(r)
    assert f"{r.axes['pitch'].settling_s:.2f} s" in text and "p50" in text and "p99" in text


def test_the_schedule_is_scored_after_its_last_step(reference_files: list[Path]) -> None:
    path = next(p for p in reference_files if p.stem == "schedule")
    r = compute_report(load_recording(path))
    assert r.t_from == pytest.approx(45.0)
    assert r.duration_s == pytest.approx(48.0)
    # 2 m north, 1 m down, 90 deg yaw, 30 deg pitch, then home: errors right after the step
    assert r.axes["x"].max_abs == pytest.approx(2.0, abs=1e-6)
    assert r.axes["yaw"].settling_s is None or r.axes["yaw"].settling_s > 0.0


def test_the_figure_is_written(
    tmp_path: Path, reference_files: list[Path], capsys: pytest.CaptureFixture[str]
) -> None:
    import matplotlib.image

    path = next(p for p in reference_files if p.stem == "current")
    png = tmp_path / "fig.png"
    assert hil_main(["report", str(path), "--png", str(png)]) == 0
    out = capsys.readouterr().out
    assert f"figure: {png}" in out and "settling" in out and "tau_d_hat[0] X" in out
    img = matplotlib.image.imread(png)
    assert img.shape[:2] == (990, 1260)
    assert float(img[..., :3].std()) > 0.05  # not a blank canvas
    rec = load_recording(path)
    assert plot_report(rec, compute_report(rec), tmp_path / "b" / "x.png").is_file()
    assert hil_main(["report", str(tmp_path / "missing.mcap")]) == 2


def test_a_recording_without_the_true_state_has_no_truth_metrics(
    reference_files: list[Path],
) -> None:
    # an ideal plant publishes no {ns}/plant/truth: the measured state is the true one
    r = compute_report(load_recording(next(p for p in reference_files if p.stem == "pitch90")))
    assert r.truth is None and "true state" not in format_report(r)
