"""Campaign throughput: runs per second on one worker and on every core (the speed-up, against
the core count), and what the scheduler costs per run.

1. ``random_goals`` runs of ``--duration`` s (default 10 s simulated), in process (one worker)
   and on a local pool of every core.
2. Trivially short runs (two control periods), so that a run's wall time is nearly all
   overhead: in process (drawing, building the scenario and plant, scoring), then on the local
   pool and on a Dask cluster of the same size (scheduler and workers as processes on loopback).
   The scheduler's overhead per run is the worker time a run takes there (wall x workers / runs)
   less what it takes in process.

Usage: ``.venv/bin/python bench/bench_campaign.py [--runs N] [--duration S] [--short-runs N]``.
"""

from __future__ import annotations

import argparse
import os
import sys

from hil.campaign import load_campaign
from hil.campaign_run import default_workers, run_campaign
from hil.run import warm_kernels


def _rate(camp: object, **kw: object) -> tuple[float, float]:
    out = run_campaign(camp, **kw)  # type: ignore[arg-type]
    assert len(out.rows) == camp.runs and not any(r["error"] for r in out.rows), [  # type: ignore[attr-defined]
        r["error"] for r in out.rows if r["error"]
    ]
    return out.wall_s, len(out.rows) / out.wall_s


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--runs", type=int, default=0, help="runs of part 1 (default 4 per core)")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated s per run, part 1")
    ap.add_argument("--short-runs", type=int, default=200, help="runs of part 2")
    ap.add_argument("--no-dask", action="store_true", help="skip the Dask cluster")
    args = ap.parse_args(argv)
    cores = default_workers()
    warm_kernels()
    runs = args.runs or 4 * cores
    camp = load_campaign("random_goals", runs=runs, duration=args.duration)
    print(f"campaign random_goals, {runs} runs of {args.duration:g} s simulated; {cores} cores "
          f"(os.cpu_count {os.cpu_count()}), load average {os.getloadavg()[0]:.1f}")  # fmt: skip
    w1, r1 = _rate(camp, workers=1)
    print(
        f"  1 worker (in process): {r1:6.2f} runs/s ({w1:.1f} s; "
        f"{args.duration * r1:.0f} s simulated per wall second)"
    )
    if cores > 1:
        wn, rn = _rate(camp, workers=cores)
        print(
            f"  {cores} workers (local pool): {rn:6.2f} runs/s ({wn:.1f} s); speed-up "
            f"{rn / r1:.2f} on {cores} cores ({100 * rn / r1 / cores:.0f} % of linear)"
        )

    short = load_campaign("random_goals", runs=args.short_runs, duration=0.02)
    print(f"trivially short runs (0.02 s simulated, 2 control periods), {args.short_runs} runs:")
    w1, _ = _rate(short, workers=1)
    per_run = w1 / args.short_runs
    print(f"  in process: {per_run * 1e3:.2f} ms per run (draw, scenario, plant, loop, score)")

    def overhead(what: str, wall: float, n_workers: int) -> None:
        worker_time = wall * n_workers / args.short_runs
        print(f"  {what}: {args.short_runs / wall:7.1f} runs/s; {worker_time * 1e3:.2f} ms of "
              f"worker time per run: scheduler overhead {(worker_time - per_run) * 1e3:.2f} ms "
              "per run")  # fmt: skip

    n = max(cores, 2)
    wp, _ = _rate(short, workers=n)
    overhead(f"local pool, {n} workers", wp, n)
    if not args.no_dask:
        try:
            from distributed import LocalCluster
        except ImportError:
            print("  Dask: not installed (pip install 'dp-hil[cluster]')")
            return 0
        with LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                          host="127.0.0.1", dashboard_address=None) as cluster:  # fmt: skip
            _rate(
                load_campaign("random_goals", runs=n, duration=0.02),
                scheduler=cluster.scheduler_address,
            )  # the workers import and load kernels
            wd, _ = _rate(short, scheduler=cluster.scheduler_address)
            overhead(f"Dask ({n} worker processes on loopback)", wd, n)
    return 0


if __name__ == "__main__":
    sys.exit(main())
