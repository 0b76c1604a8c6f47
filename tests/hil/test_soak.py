"""Soak: a long realtime run at 100 Hz with the recorder (not in the default run: ``make soak``).

Reports, per minute: state-to-wrench latency percentiles (the plant's own figure at the end, and
the observer's per window), each process's resident memory, and message loss (states published
by the plant against states and wrenches in the recording). DP_HIL_SOAK_SECONDS sets the length
(default 1800 s, 30 minutes).
"""

from __future__ import annotations

import itertools
import os
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from support import SLACK

from hil.run import RunOptions, run_scenario
from physics.scenario import Mode, load_scenario

pytestmark = [pytest.mark.soak, pytest.mark.integration]


def _rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _pids(namespace: str) -> dict[str, int]:
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if namespace in cmd:
            for name in ("dp_service", "plant_service", "recordings.recorder"):
                if f"-m {name}" in cmd:
                    out[name] = int(d.name)
    return out


def test_soak_realtime_with_recorder(tmp_path: Path) -> None:
    import dataclasses

    seconds = float(os.environ.get("DP_HIL_SOAK_SECONDS", "1800"))
    sc = dataclasses.replace(load_scenario("current"), duration=seconds, mode=Mode.REALTIME)
    ns = f"soak/t{uuid.uuid4().hex[:8]}"
    rec = tmp_path / "soak.mcap"
    opts = RunOptions(port=0, namespace=ns, log_dir=tmp_path, recording=rec)
    result: dict[str, Any] = {}
    runner = threading.Thread(target=lambda: result.update(res=run_scenario(sc, opts)))
    runner.start()
    samples: list[tuple[float, dict[str, int | None]]] = []
    t0 = time.monotonic()
    while runner.is_alive():
        runner.join(timeout=min(60.0, max(5.0, seconds / 30)))
        pids = _pids(ns)
        if pids:
            samples.append((time.monotonic() - t0, {n: _rss_kib(p) for n, p in pids.items()}))
    res = result["res"]
    ps = res.plant_summary
    from recordings.recording import load_recording

    recd = load_recording(rec)
    n_states = len(np.unique(recd.state_stamp_ns))
    print(f"\nsoak {seconds:g} s realtime at {sc.rate_hz:g} Hz: "
          f"plant published {ps['steps']} states, "
          f"late {ps['late_periods']}, zero-thrust {ps['zero_thrust_periods']}, overruns "
          f"{ps.get('overruns', 0)}, latency p50 {ps['latency_us_p50']:.0f} us, p99 "
          f"{ps['latency_us_p99']:.0f} us; recording holds {n_states} states")  # fmt: skip
    # latency over time from the recording: wrench log time minus the answered state's log time
    first_log = dict(
        zip(recd.state_stamp_ns.tolist()[::-1], recd.state_log_ns.tolist()[::-1], strict=True)
    )
    pairs = [
        (first_log[s], w - first_log[s])
        for s, w in zip(recd.wrench_stamp_ns.tolist(), recd.wrench_log_ns.tolist(), strict=True)
        if s in first_log
    ]
    t_log = np.array([p[0] for p in pairs], dtype=np.float64)
    lat = np.array([p[1] for p in pairs], dtype=np.float64) / 1e3
    window = max(10.0, seconds / 30) * 1e9
    edges = np.arange(t_log.min(), t_log.max() + window, window)
    for a, b in itertools.pairwise(edges):
        w = lat[(t_log >= a) & (t_log < b)]
        if len(w):
            print(f"  t = {(a - edges[0]) / 1e9:7.0f} s  "
                  f"latency p50 {np.percentile(w, 50):6.0f} us, "
                  f"p99 {np.percentile(w, 99):6.0f} us, max {w.max():6.0f} us "
                  f"({len(w)} pairs)")  # fmt: skip
    for t, rss in samples:
        print(f"  t = {t:7.0f} s  RSS "
              + ", ".join(f"{k} {v / 1024:.1f} MiB" for k, v in rss.items()
                          if v is not None))  # fmt: skip
    # message loss: every published state was recorded and answered
    assert n_states == ps["steps"]
    assert ps["wrenches"] >= ps["steps"] - 1
    assert ps["late_periods"] <= min(0.01 * SLACK, 0.5) * ps["steps"], ps
    # memory: no process grows by more than 20 % (and 20 MiB) from its first sample to its last
    if len(samples) >= 2:
        first, last = samples[0][1], samples[-1][1]
        for name, v0 in first.items():
            v1 = last.get(name)
            if v0 is not None and v1 is not None:
                assert v1 - v0 <= max(0.2 * v0, 20 * 1024), f"{name} grew {v0} -> {v1} KiB"
    m = res.metrics()
    assert m.finite and np.isfinite(res.eta).all()
