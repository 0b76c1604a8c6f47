"""What a flood of operator inputs costs the realtime loop (target: at most +1 ms on the p99).

In alternating rounds, the same realtime run (plant-service and dp-service as separate processes,
100 Hz, pitch90) with nothing beside it, then beside a busy process (``while True: pass``, the
anchor: what one more busy process costs the loop on this machine), then with a flooder: a
third process that puts setpoints and resets on the run's namespace as fast as Zenoh takes
them. dp-service keeps the newest 8 samples of each input key and applies only the newest per
period, so the flood should cost no more than the CPU it takes from the loop. Printed: the
state-to-wrench latency p99 (dp-service's answer as the plant measures it) and late periods of
each round; the p99 differences flood - busy (the figure against the target) and flood - quiet
(medians). On a 2-core machine flood - quiet is mostly the CPU the flooder itself takes. The
last stdout line is the figure as JSON (bench/run_all.py's format).

Usage: ``.venv/bin/python bench/bench_flood.py [--seconds S] [--rounds R]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_hil_loop import hil_loop

TARGET_US = 1000.0


def flood(connect: str, namespace: str) -> None:
    """Put setpoints and resets on ``namespace`` as fast as possible until killed."""
    import zenoh

    from interfaces.keys import Keys
    from interfaces.messages import Setpoint
    from runtime.session import SessionSettings, zenoh_config

    keys = Keys(namespace)
    with zenoh.open(zenoh_config(SessionSettings(connect=(connect,), listen=()))) as s:
        sp = s.declare_publisher(keys.setpoint)
        rs = s.declare_publisher(keys.reset)
        k = 0
        t0 = time.monotonic()
        while True:
            x = 0.001 * (k % 100)
            sp.put(Setpoint(stamp_ns=k, eta_d=[x, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0]).to_bytes())
            if k % 10 == 0:
                rs.put(b"")
            k += 1
            if k % 20000 == 0:
                print(f"  flooder: {k / (time.monotonic() - t0):.0f} setpoints/s", flush=True)


def main() -> int:
    if sys.argv[1:2] == ["--flood"]:  # the flooder: --flood --connect EP --namespace NS
        flood(sys.argv[3], sys.argv[5])
        return 0
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seconds", type=float, default=15.0, help="length of each run, s")
    ap.add_argument("--rounds", type=int, default=3, help="quiet/busy/flood triples")
    ap.add_argument(
        "--rt-priority",
        type=int,
        default=None,
        metavar="N",
        help="run both services with --rt-priority N (the flooder stays normal)",
    )
    args = ap.parse_args()
    rt = [] if args.rt_priority is None else ["--rt-priority", str(args.rt_priority)]
    steps = int(args.seconds * 100)
    flooder = [sys.executable, __file__, "--flood"]
    busy = [sys.executable, "-c", "while True: pass"]
    over_quiet: list[float] = []
    over_busy: list[float] = []
    with tempfile.TemporaryDirectory(prefix="bench-flood-") as d:
        work = Path(d)
        for r in range(args.rounds):
            quiet = hil_loop(steps, 100.0, "realtime", work, service_args=rt)
            anchor = hil_loop(steps, 100.0, "realtime", work, beside=busy, service_args=rt)
            loud = hil_loop(steps, 100.0, "realtime", work, beside=flooder, service_args=rt)
            over_quiet.append(loud["latency_us_p99"] - quiet["latency_us_p99"])
            over_busy.append(loud["latency_us_p99"] - anchor["latency_us_p99"])
            print(
                f"round {r + 1}: p99 quiet {quiet['latency_us_p99']:.0f} us (late "
                f"{quiet['late_periods']}), busy {anchor['latency_us_p99']:.0f} us (late "
                f"{anchor['late_periods']}), flood {loud['latency_us_p99']:.0f} us (late "
                f"{loud['late_periods']}); flood - busy {over_busy[-1]:+.0f} us, "
                f"flood - quiet {over_quiet[-1]:+.0f} us",
                flush=True,
            )
    med_busy = statistics.median(over_busy)
    med_quiet = statistics.median(over_quiet)
    ok = med_busy <= TARGET_US
    print(
        f"p99 flood - busy: median {med_busy:+.0f} us; flood - quiet: median {med_quiet:+.0f} us "
        f"over {args.rounds} rounds (target flood - busy <= {TARGET_US:.0f} us): "
        f"{'met' if ok else 'MISSED'}"
    )
    row = {
        "figure": f"100 Hz realtime p99 under an input flood (median of {args.rounds})",
        "anchor": "the same beside a busy process, alternating",
        "value": f"{med_busy:+.0f} us over busy, {med_quiet:+.0f} us over quiet",
        "ratio": f"{med_busy:+.0f} us",
        "target": f"<= +{TARGET_US:.0f} us",
        "pass": ok,
    }
    print(json.dumps({"rows": [row]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
