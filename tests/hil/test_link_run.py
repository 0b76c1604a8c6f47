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
from interfaces.actuation import ActuationSpec
from interfaces.link import LinkSpec, PathSpec, QuantitySpec, SensorSpec
from interfaces.scenario import load_scenario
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
    # hil report draws the true state against the measured one
    from recordings.report import report_file

    _, png = report_file(res.recording, tmp_path / "report.png")
    assert png.stat().st_size > 10_000
    # hil run scores the true state, as the in-process loop does
    m, m_ref = res.metrics(), ref.metrics()
    assert m.max_position_error_m == pytest.approx(m_ref.max_position_error_m, abs=1e-12)
    assert m.attitude_settling_s == m_ref.attitude_settling_s
