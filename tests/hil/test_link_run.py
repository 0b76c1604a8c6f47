"""Sensors, link and thrusters across processes: plant-service and dp-service (with its delay guard
and projection) give the run the in-process loop gives."""

from __future__ import annotations

import dataclasses
import uuid
from pathlib import Path

import numpy as np
import pytest

from hil.run import RunOptions, run_scenario
from hil.sim import simulate
from physics.actuation import ActuationSpec
from physics.link import LinkSpec, PathSpec, QuantitySpec, SensorSpec
from physics.scenario import load_scenario
from recordings.recording import load_recording

pytestmark = pytest.mark.integration


def test_a_noisy_delayed_lossy_thruster_level_lockstep_run_matches_the_in_process_loop(
    tmp_path: Path,
) -> None:
    sc = dataclasses.replace(
        load_scenario("pitch90"), duration=3.0, seed=11, controller="bluerov2_heavy_tether",
        link=LinkSpec(state=PathSpec(delay=0.03, jitter=0.02, dropout=0.05),
                      wrench=PathSpec(delay=0.02, jitter=0.01, dropout=0.05)),
        sensors=SensorSpec(position=QuantitySpec(rate_hz=10.0, noise=0.02, bias_walk=0.002),
                           attitude=QuantitySpec(noise=0.3), velocity=QuantitySpec(noise=0.01),
                           rate=QuantitySpec(noise=0.5, bias_walk=0.05)),
        actuation=ActuationSpec("thrusters", motor_time_constant=0.05),
    )  # fmt: skip
    ref = simulate(sc)
    seen = ~np.isnan(ref.eta_meas[:, 0])
    assert 0 < int((~seen).sum()) < 0.15 * len(seen)  # some states were lost
    res = run_scenario(sc, RunOptions(port=0, namespace=f"test/t{uuid.uuid4().hex[:10]}",
                                      log_dir=tmp_path, recording=tmp_path))  # fmt: skip
    period = round(1e9 / sc.rate_hz)
    # the controller got exactly the measured states the in-process loop's controller got
    np.testing.assert_array_equal(res.stamps_ns, np.nonzero(seen)[0] * period)
    np.testing.assert_allclose(res.eta, ref.eta_meas[seen], rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.nu, ref.nu_meas[seen], rtol=0, atol=1e-12)
    assert res.plant_summary["lost_states"] == int((~seen).sum())
    # and the plant's true state, recorded next to it, is the in-process loop's true state
    assert res.recording is not None
    rec = load_recording(res.recording)
    np.testing.assert_array_equal(rec.truth_stamp_ns, np.arange(sc.steps + 1) * period)
    np.testing.assert_allclose(rec.eta_true, ref.eta, rtol=0, atol=1e-12)
    assert not np.allclose(rec.eta_true[seen], rec.eta[: int(seen.sum())], atol=1e-3)
    # hil report draws the true state against the measured one, and scores both
    from recordings.report import errors, format_report, report_file

    rpt, png = report_file(res.recording, tmp_path / "report.png")
    assert png.stat().st_size > 10_000
    tm = rpt.truth
    assert tm is not None and tm.true_states == sc.steps + 1 and tm.lost == int((~seen).sum())
    assert tm.compared == int(seen.sum())
    e_true, angle_true = errors(ref.eta, ref.eta_d)
    for i, ax in enumerate(("x", "y", "z", "roll", "pitch", "yaw")):
        assert tm.axes[ax].rms == pytest.approx(np.sqrt(np.mean(e_true[:, i] ** 2)), rel=1e-9)
        assert tm.axes[ax].final == pytest.approx(e_true[-1, i], rel=1e-9, abs=1e-12)
    assert tm.final_attitude_deg == pytest.approx(angle_true[-1], rel=1e-9)
    d_p = ref.eta_meas[seen, :3] - ref.eta[seen, :3]
    d_v = ref.nu_meas[seen] - ref.nu[seen]
    d_q, _ = errors(ref.eta_meas[seen], ref.eta[seen])
    for i, c in enumerate(("x", "y", "z")):
        mean, rms, mx = tm.measured[c]
        assert mean == pytest.approx(d_p[:, i].mean(), rel=1e-9, abs=1e-12)
        assert rms == pytest.approx(np.sqrt(np.mean(d_p[:, i] ** 2)), rel=1e-9)
        assert mx == pytest.approx(np.abs(d_p[:, i]).max(), rel=1e-9)
    for i, c in enumerate(("roll", "pitch", "yaw")):
        assert tm.measured[c][1] == pytest.approx(np.sqrt(np.mean(d_q[:, 3 + i] ** 2)), rel=1e-9)
    for i, c in enumerate(("u", "v", "w", "p", "q", "r")):
        want = np.sqrt(np.mean(d_v[:, i] ** 2)) * (1.0 if i < 3 else 180.0 / np.pi)
        assert tm.measured[c][1] == pytest.approx(want, rel=1e-9)
    assert 0.005 < tm.measured["x"][1] < 0.2  # the 2 cm noise, the hold and the delay
    text = format_report(rpt)
    assert "measured minus true at the same stamp" in text and "(true)" not in text
    # hil run scores the true state, as the in-process loop does
    m, m_ref = res.metrics(), ref.metrics()
    assert m.max_position_error_m == pytest.approx(m_ref.max_position_error_m, abs=1e-12)
    assert m.attitude_settling_s == m_ref.attitude_settling_s
