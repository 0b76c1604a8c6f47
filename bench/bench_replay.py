"""Replay speed: recorded states re-run through the controller and compared, per second.

For each reference recording (recordings/reference/*.mcap), times ``recordings.replay.replay``
end to end (read, decode, ControllerLoop.on_state, compare) over R repetitions and prints the
median rate in states/s, next to the median of the controller step alone
(``dp_service.controller.step`` over the same states), which bounds it.
Target: >= 30,000 states/s (a 1-hour 100 Hz run in about 12 s).
Usage: ``.venv/bin/python bench/bench_replay.py [R]`` (default 7).
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

from dp_service.controller import Estimates, step
from recordings.recording import load_recording
from recordings.replay import recorded_setup, replay

REFERENCE = Path(__file__).resolve().parent.parent / "recordings" / "reference"


def _step_only(path: Path) -> float:
    """Median us per controller step over the recording's states (setpoint: the first pose)."""
    rec = load_recording(path)
    from recordings.mcap_scan import scan_mcap

    setup = recorded_setup(scan_mcap(path))
    cfg = setup.controller
    eta_d = setup.settings.schedule[0].eta_d if setup.settings.schedule else rec.eta[0]
    states = list(zip(rec.eta, rec.nu, strict=True))
    runs = []
    for _ in range(3):
        est = Estimates.zero()
        t0 = time.perf_counter()
        for eta, nu in states:
            _, est, _ = step(cfg, est, eta, nu, eta_d, 0.01)
        runs.append((time.perf_counter() - t0) / len(states) * 1e6)
    return statistics.median(runs)


def _setup_ms(path: Path) -> float:
    """Median time of the fixed per-file set-up (controller config and vehicle from metadata)."""
    from recordings.mcap_scan import scan_mcap

    contents = scan_mcap(path)
    runs = []
    for _ in range(5):
        t0 = time.perf_counter()
        recorded_setup(contents)
        runs.append(time.perf_counter() - t0)
    return statistics.median(runs) * 1e3


def main() -> int:
    reps = int(sys.argv[1]) if len(sys.argv) > 1 else 7
    files = sorted(REFERENCE.glob("*.mcap"))
    if not files:
        print(f"no recordings in {REFERENCE}")
        return 1
    total_states = 0
    total_time = 0.0
    total_setup = 0.0
    for path in files:
        replay(path)  # warm-up (imports, caches)
        times = []
        for _ in range(reps):
            t0 = time.perf_counter()
            res = replay(path)
            times.append(time.perf_counter() - t0)
        med = statistics.median(times)
        setup = _setup_ms(path) / 1e3
        total_states += res.states
        total_time += med
        total_setup += setup
        assert res.ok, f"{path.name}: replay differs"
        print(
            f"{path.name:14s} {res.states:5d} states  median {med * 1e3:6.1f} ms "
            f"(set-up {setup * 1e3:4.1f} ms)  {res.states / med:6.0f} states/s end to end, "
            f"{res.states / (med - setup):6.0f} without the set-up  "
            f"({(med - setup) / res.states * 1e6:4.1f} us/state; controller step alone "
            f"{_step_only(path):4.1f} us)"
        )
    steady = total_states / (total_time - total_setup)
    print(
        f"all reference recordings: {total_states / total_time:.0f} states/s end to end, "
        f"{steady:.0f} states/s without the fixed per-file set-up (target >= 30000); "
        f"a 1-hour 100 Hz run (360,000 states) in about {360_000 / steady:.0f} s; "
        f"median of {reps} runs each"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
