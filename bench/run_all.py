"""Run every benchmark under bench/ one after the other and print their figures (``make bench``).

Each script runs as its own process (some start services of their own), with its printout
passed through as it comes. Benchmarks that need the most quiet (the separate-process loop,
the bridge) run last, and nothing else should run on the machine meanwhile: on 2 shared cores
the figures are only as good as the machine is idle. A script that fails does not stop the
rest; the summary names it and the exit code is 1.

Usage: .venv/bin/python bench/run_all.py [--quick] [NAME ...]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

ORDER = ["controller", "plant", "closed_loop", "codecs", "allocation", "replay", "campaign",
         "recorder", "bridge", "hil_loop", "flood"]  # fmt: skip
"""Benchmark names (bench_<name>.py) in the order they run."""

QUICK = {
    "hil_loop": ["--steps", "5000", "--rounds", "1", "--realtime-seconds", "5"],
    "plant": ["--repeats", "1"],
    "flood": ["--seconds", "5", "--rounds", "1"],
    "campaign": ["--runs", "4", "--duration", "5", "--short-runs", "40"],
}
"""Arguments that make the slow ones short, for --quick (figures then only indicative)."""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("names", nargs="*", metavar="NAME", help=f"only these, of: {', '.join(ORDER)}")
    ap.add_argument("--quick", action="store_true", help="shorter runs of the slow benchmarks")
    args = ap.parse_args(argv)
    unknown = [n for n in args.names if n not in ORDER]
    if unknown:
        ap.error(f"unknown benchmark(s) {unknown}; expected some of {ORDER}")
    names = args.names or ORDER
    failed: list[str] = []
    t_all = time.monotonic()
    for i, name in enumerate(names, 1):
        script = HERE / f"bench_{name}.py"
        extra = QUICK.get(name, []) if args.quick else []
        print(f"\n=== [{i}/{len(names)}] {script.name} {' '.join(extra)}", flush=True)
        t0 = time.monotonic()
        code = subprocess.call([sys.executable, str(script), *extra])
        print(f"=== {script.name}: exit {code} after {time.monotonic() - t0:.0f} s", flush=True)
        if code != 0:
            failed.append(name)
    print(f"\n{len(names) - len(failed)} of {len(names)} benchmarks ran in "
          f"{time.monotonic() - t_all:.0f} s"
          + (f"; FAILED: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
