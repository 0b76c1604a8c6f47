"""``hil campaign``: many randomised runs of a scenario, on every core or on a Dask cluster."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

from interfaces.errors import ConfigError
from interfaces.validation import MAX_DURATION_S
from runtime import cli

__all__ = ["DESCRIPTION", "add_arguments", "run_args"]

DESCRIPTION = """\
Run a campaign: many randomised runs of one base scenario (see hil/campaigns/random_goals.toml).
Writes DIR/results.parquet (one row per run), DIR/distributions.png and DIR/failures/ (each failed
run's scenario file; with --record-failures its MCAP too), and prints a summary. Exit 0 if every
run passed, 1 if some failed, 2 for a bad file or flag, 130 after Ctrl-C (what finished is
written). `hil campaign --rerun DIR/results.parquet ROW` runs one row again and compares."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``hil campaign``."""
    from hil.campaign import MAX_RUNS, builtin_campaigns

    p.add_argument(
        "campaign",
        nargs="?",
        type=cli.nonempty,
        help=f"campaign file, or a built-in one: {', '.join(builtin_campaigns())}",
    )
    p.add_argument(
        "--rerun",
        nargs=2,
        metavar=("RESULTS", "ROW"),
        help="run row ROW (its run index) of a results table again, exactly as the "
        "campaign drew it, and compare with the row (exit 1 if it differs)",
    )
    p.add_argument(
        "--workers",
        type=cli.integer(1, 1024, what="a number of workers"),
        help="local worker processes (default: every core; 1: in this process)",
    )
    p.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="run on this Dask distributed scheduler instead of local workers "
        "(needs the 'cluster' extra: dask, distributed)",
    )
    p.add_argument(
        "--separate-processes",
        action="store_true",
        help="each run as a lockstep `hil run` (plant-service, dp-service over Zenoh "
        "on its own loopback port and namespace) instead of in process",
    )
    p.add_argument(
        "--record-failures",
        action="store_true",
        help="record each failed run (as a lockstep `hil run` with the recorder) to "
        "DIR/failures/run-N.mcap, for hil replay and hil report",
    )
    p.add_argument(
        "--config",
        type=cli.nonempty,
        help="controller config (gains) for every run, overriding the campaign's",
    )
    p.add_argument(
        "--runs",
        type=cli.integer(1, MAX_RUNS, what="a number of runs"),
        help="override the campaign's number of runs",
    )
    p.add_argument(
        "--seed", type=cli.integer(0, 2**63 - 1, what="a seed"), help="override the campaign's seed"
    )
    p.add_argument(
        "--duration", type=cli.seconds(hi=MAX_DURATION_S), help="override the runs' duration, s"
    )
    p.add_argument(
        "-o",
        "--out",
        type=cli.nonempty,
        metavar="DIR",
        help="where the results go (default campaigns/<time>-<name>)",
    )


def _check(args: argparse.Namespace) -> None:
    if (args.campaign is None) == (args.rerun is None):
        msg = "give a campaign file, or --rerun RESULTS ROW (not both)"
        raise ConfigError(msg)
    if args.scheduler is not None:
        if not args.scheduler.startswith(("tcp://", "tls://")):
            msg = f"--scheduler: expected tcp://HOST:PORT, got {args.scheduler!r}"
            raise ConfigError(msg)
        if args.workers is not None:
            msg = "--scheduler and --workers: give one (the cluster has its own workers)"
            raise ConfigError(msg)


def run_args(args: argparse.Namespace) -> int:
    """Entry point of ``hil campaign``."""
    _check(args)
    if args.rerun is not None:
        return _rerun(args)
    from hil.campaign import load_campaign
    from hil.campaign_results import (
        RunSettings,
        summary,
        write_failures,
        write_figure,
        write_table,
    )
    from hil.campaign_run import default_workers, run_campaign
    from hil.run import warm_kernels

    camp = load_campaign(args.campaign, config=args.config, runs=args.runs, seed=args.seed,
                         duration=args.duration)  # fmt: skip
    out = Path(args.out or f"campaigns/{time.strftime('%Y%m%d-%H%M%S')}-{camp.name}")
    cli.writable_dir(out, "--out")
    workers = args.workers or default_workers()
    settings = RunSettings(
        config=args.config,
        runs=args.runs,
        seed=args.seed,
        duration=args.duration,
        separate_processes=args.separate_processes,
    )
    print(f"campaign {camp.name}: {camp.description}")
    where = f"Dask scheduler {args.scheduler}" if args.scheduler else (
        f"{workers} local worker{'s' if workers > 1 else ''}")  # fmt: skip
    print(
        f"  {camp.runs} runs of {Path(camp.base_path).stem} ({camp.base['duration']:g} s each), "
        f"seed {camp.seed}, {len(camp.vary) + len(camp.plant_scale)} randomised fields; "
        f"{'as separate processes' if args.separate_processes else 'in process'} on {where}"
    )
    warm_kernels()  # once here; forked workers inherit the loaded kernels
    outcome = run_campaign(
        camp,
        workers=workers,
        scheduler=args.scheduler,
        separate_processes=args.separate_processes,
        record_failures=args.record_failures,
        progress_out=sys.stderr,
    )
    rows = outcome.rows
    if outcome.interrupted:
        print(f"  interrupted: {len(rows)} of {camp.runs} runs finished and are kept",
              file=sys.stderr)  # fmt: skip
    if not rows:
        return 130 if outcome.interrupted else 1
    table = out / "results.parquet"
    write_table(camp, rows, table, settings)
    png = out / "distributions.png"
    write_figure(camp, rows, png)
    failures = write_failures(camp, rows, out / "failures")
    rate = len(rows) / outcome.wall_s if outcome.wall_s > 0 else math.nan
    print(f"  {len(rows)} runs in {outcome.wall_s:.1f} s wall ({rate:.2f} runs/s)")
    print(summary(camp, rows))
    for d in outcome.worker_deaths:
        print(f"  {d}", file=sys.stderr)
    print(f"  results: {table}\n  figure: {png}")
    if failures:
        n_mcap = sum(p.suffix == ".mcap" for p in failures)
        print(
            f"  failed runs: {out / 'failures'} ({len(failures) - n_mcap} scenario files"
            + (f", {n_mcap} recordings" if n_mcap else "")
            + ")"
        )
    print(f"  re-run a row: hil campaign --rerun {table} ROW")
    if outcome.interrupted:
        return 130
    return 0 if all(r["pass"] for r in rows) else 1


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)


def _rerun(args: argparse.Namespace) -> int:
    from hil.campaign_results import load_results
    from hil.campaign_run import METRIC_COLUMNS, RunTask, run_task

    results, row_s = args.rerun
    camp, settings, rows = load_results(Path(results))
    try:
        run = int(row_s)
    except ValueError:
        run = -1
    by_run = {int(r["run"]): r for r in rows}
    if run not in by_run:
        msg = (f"--rerun {results} {row_s}: expected a run index of the table "
               f"(0..{camp.runs - 1}, {len(rows)} rows)")  # fmt: skip
        raise ConfigError(msg)
    old = by_run[run]
    print(
        f"campaign {camp.name}, seed {camp.seed}, run {run}: running it again "
        f"({'as separate processes' if settings.separate_processes else 'in process'})"
    )
    new = run_task(RunTask(camp, run, separate_processes=settings.separate_processes))
    if new["error"]:
        print(f"  the run could not be done: {new['error']}", file=sys.stderr)
    differ = []
    for k in ("pass", *METRIC_COLUMNS):
        same = _same(old.get(k), new.get(k))
        print(f"  {k:26s} table {old.get(k)!r:>24}  now {new.get(k)!r:>24}"
              f"{'' if same else '  DIFFERENT'}")  # fmt: skip
        if not same:
            differ.append(k)
    drawn = [k for k in old if k.startswith("draw.") and not _same(old[k], new.get(k))]
    if drawn:
        print(f"  the draws differ too: {', '.join(drawn)}", file=sys.stderr)
    if differ or drawn:
        print(f"  run {run} differs from the table ({', '.join(differ + drawn)})", file=sys.stderr)
        return 1
    print(f"  run {run} reproduces the table's row exactly")
    return 0
