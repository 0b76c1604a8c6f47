"""``hil run``: the scenario as separate OS processes over loopback Zenoh."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest
from support import Alive

from hil.run import RunOptions, run_scenario
from physics.scenario import load_scenario

pytestmark = pytest.mark.integration


def _opts(tmp_path: Path) -> RunOptions:
    return RunOptions(
        port=0, namespace=f"test/t{uuid.uuid4().hex[:10]}", log_dir=tmp_path, recording=tmp_path
    )


def test_lockstep_pitch90_converges_across_processes(tmp_path: Path) -> None:
    sc = load_scenario("pitch90")
    res = run_scenario(sc, _opts(tmp_path))
    m = res.metrics()
    assert len(res.t) == sc.steps + 1
    assert m.finite
    assert m.attitude_settling_s is not None and m.attitude_settling_s < 5.0
    assert m.position_settling_s is not None and m.position_settling_s < 15.0
    assert res.plant_summary["steps"] == sc.steps + 1
    assert res.plant_summary["wrenches"] in (sc.steps, sc.steps + 1)  # the last may race the stop
    assert res.controller_status is not None and res.controller_status.rejected_total == 0
    assert not res.controller_status.singular


def test_lockstep_is_deterministic_and_matches_the_in_process_loop(tmp_path: Path) -> None:
    from hil.sim import simulate

    sc = dataclasses.replace(load_scenario("schedule"), duration=14.0)
    a = run_scenario(sc, _opts(tmp_path / "a"))
    b = run_scenario(sc, _opts(tmp_path / "b"))
    assert len(a.t) == len(b.t) == sc.steps + 1
    assert np.array_equal(a.stamps_ns, b.stamps_ns)
    assert np.array_equal(a.eta, b.eta) and np.array_equal(a.nu, b.nu)
    # the wire carries float64 exactly, so the separate processes reproduce the in-process loop
    ref = simulate(sc)
    np.testing.assert_allclose(a.eta, ref.eta, rtol=0, atol=1e-12)


def _pids_with(text: str) -> list[int]:
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if text in cmd:
                pids.append(int(d.name))
    return pids


@pytest.mark.parametrize(
    ("victim", "name"), [("plant_service", "plant-service"), ("dp_service", "dp-service")]
)
def test_a_killed_service_makes_hil_run_fail_naming_it(
    victim: str, name: str, tmp_path: Path
) -> None:
    import zenoh

    from interfaces.keys import Keys
    from runtime.session import SessionSettings, free_tcp_port, zenoh_config

    keys = Keys(f"test/t{uuid.uuid4().hex[:10]}")
    port = free_tcp_port()
    hil = subprocess.Popen(
        [sys.executable, "-m", "hil", "run", "pitch90", "--mode", "realtime", "--duration", "120",
         "--namespace", keys.namespace, "--port", str(port), "--log-dir", str(tmp_path),
         "--record", str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )  # fmt: skip
    try:
        watch = Alive()
        conf = zenoh_config(SessionSettings(connect=(f"tcp/127.0.0.1:{port}",), listen=()))
        with zenoh.open(conf) as s:
            sub = s.liveliness().declare_subscriber(keys.alive_any, watch, history=True)
            watch.wait("plant")
            watch.wait("controller")
            pids = _pids_with(f"-m {victim} --scenario")
            pids = [p for p in pids if keys.namespace in Path(f"/proc/{p}/cmdline").read_text()]
            assert len(pids) == 1
            os.kill(pids[0], signal.SIGKILL)
            code = hil.wait(60)
            sub.undeclare()
        err = hil.stderr.read() if hil.stderr else ""
        assert code != 0
        assert f"FAILED: {name} exited with code -9" in err
    finally:
        if hil.poll() is None:
            hil.kill()
            hil.wait()
    # and the launcher stopped the other service: nothing of this run is left running
    assert not [p for p in _pids_with(keys.namespace) if p != os.getpid()]
