"""Does recording slow the loop? The lockstep HIL loop with and without the recorder.

Runs the same lockstep scenario through ``hil.run.run_scenario`` (plant-service and dp-service
as separate processes over loopback Zenoh) alternately without and with the recorder attached,
R times each, and prints the plant's loop rate (states/s over the run, from its summary) for
both, their medians and the ratio with/without (the median of the rounds' ratios: each round
runs the two side by side). Target: ratio >= 0.95. The last stdout line is that figure as JSON
(bench/run_all.py's format).
The default, pitch90 at 1 kHz with a 1 ms RK4 step (one plant step per message), is the
services benchmark's heaviest message load (bench/bench_hil_loop.py (b)); ``--rate 100`` gives
the default 100 Hz scenario. The recorder runs as ``hil run`` starts it (``--receive-nice``
5 by default: the whole recorder a little nicer than the loop); ``--receive-nice 0`` measures
it at the loop's priority. Usage:
``.venv/bin/python bench/bench_recorder.py [--runs R] [--duration S] [--rate HZ]
[--receive-nice N]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import tempfile
import uuid
from pathlib import Path

from hil.run import RunOptions, run_scenario
from physics.scenario import load_scenario


def _rate(recording: Path | None, logs: Path, duration: float, rate_hz: float,
          recorder_args: list[str]) -> tuple[float, int]:  # fmt: skip
    sc = dataclasses.replace(
        load_scenario("pitch90"),
        duration=duration,
        rate_hz=rate_hz,
        plant_step=min(0.001, 1.0 / rate_hz),
    )
    opts = RunOptions(
        port=0,
        namespace=f"bench/t{uuid.uuid4().hex[:8]}",
        log_dir=logs,
        recording=recording,
        extra_args={"recorder": recorder_args},
    )
    res = run_scenario(sc, opts)
    if res.recorder_error:
        msg = f"recording failed: {res.recorder_error}"
        raise RuntimeError(msg)
    return float(res.plant_summary["rate_hz"]), int(res.plant_summary["steps"])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--runs", type=int, default=5, help="runs of each kind (default 5)")
    p.add_argument("--duration", type=float, default=10.0, help="simulated s per run (default 10)")
    p.add_argument("--rate", type=float, default=1000.0, help="state rate, Hz (default 1000)")
    p.add_argument(
        "--receive-nice",
        type=int,
        default=None,
        metavar="N",
        help="the recorder's --receive-nice (default: hil run's for lockstep)",
    )
    args = p.parse_args()
    rec_args = [] if args.receive_nice is None else ["--receive-nice", str(args.receive_nice)]
    without: list[float] = []
    with_rec: list[float] = []
    ratios: list[float] = []
    with tempfile.TemporaryDirectory(prefix="dp-hil-bench-recorder-") as d:
        tmp = Path(d)
        _rate(None, tmp, 1.0, args.rate, rec_args)  # warm-up (imports, page cache)
        for i in range(args.runs):
            r0, n = _rate(None, tmp, args.duration, args.rate, rec_args)
            r1, _ = _rate(tmp / f"run{i}.mcap", tmp, args.duration, args.rate, rec_args)
            without.append(r0)
            with_rec.append(r1)
            ratios.append(r1 / r0)
            size = (tmp / f"run{i}.mcap").stat().st_size / 1e6
            print(
                f"run {i + 1}: {n} states; without recorder {r0:7.0f} states/s, "
                f"with recorder {r1:7.0f} states/s ({size:.1f} MB)",
                flush=True,
            )
    m0, m1 = statistics.median(without), statistics.median(with_rec)
    ratio = statistics.median(ratios)
    from recordings.recorder import LOCKSTEP_RECEIVE_NICE

    nice = LOCKSTEP_RECEIVE_NICE if args.receive_nice is None else args.receive_nice
    print(
        f"lockstep loop at {args.rate:g} Hz, recorder --receive-nice {nice}, median of "
        f"{args.runs}: without recorder "
        f"{m0:.0f} states/s, with recorder {m1:.0f} states/s; ratio (median of the rounds') "
        f"{ratio:.3f} (target >= 0.95)"
    )
    print(
        json.dumps(
            {
                "rows": [
                    {
                        "figure": f"lockstep {args.rate:g} Hz loop rate with the recorder",
                        "anchor": f"without it, alternating ({m0:.0f} states/s)",
                        "value": f"{m1:.0f} states/s",
                        "ratio": ratio,
                        "target": ">= 0.95",
                        "pass": ratio >= 0.95,
                    }
                ]
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
