"""Run the benchmarks under bench/ one after the other and print one table (``make bench``).

Each script runs as its own process (some start services of their own), with its printout
passed through as it comes. The ones that need the most quiet (the separate-process loop, the
bridge) run last, and nothing else should run on the machine meanwhile. A script that fails does
not stop the rest; the summary names it and the exit code is 1.

The table: every figure a script reports against an anchor measured in the same run. A script
reports its figures on its LAST stdout line, one JSON object::

    {"rows": [{"figure": "lockstep loop rate", "anchor": "raw Zenoh ping-pong",
               "value": "5123 steps/s", "ratio": 0.93, "target": ">= 0.9", "pass": true}]}

``figure``, ``anchor`` (what it is measured against, with the anchor's own figure if useful),
``value`` (the figure itself, with its unit) and ``target`` are text; ``ratio`` is a number
(printed to 3 decimals) or a text such as ``"+0.05 pp"`` for a difference; ``pass`` is a bool.
A script in ``ANCHORED`` whose last line is not such an object (or that failed) gets the row
"not reported". Scripts outside ``ANCHORED`` (absolute speeds of the pieces) print only.

Usage: .venv/bin/python bench/run_all.py [--quick] [NAME ...]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent

ORDER = ["controller", "plant", "closed_loop", "codecs", "allocation", "replay", "campaign",
         "mcap_writer", "recorder", "bridge", "hil_loop", "flood"]  # fmt: skip
"""Benchmark names (bench_<name>.py) in the order they run."""

ANCHORED = ["hil_loop", "recorder", "mcap_writer", "flood", "replay", "bridge"]
"""The scripts that report rows for the table (in its order)."""

QUICK = {
    "hil_loop": ["--steps", "5000", "--rounds", "3", "--realtime-seconds", "5"],
    "plant": ["--repeats", "1"],
    "flood": ["--seconds", "5", "--rounds", "1"],
    "campaign": ["--runs", "4", "--duration", "5", "--short-runs", "40"],
    "recorder": ["--runs", "2", "--duration", "3"],
    "mcap_writer": ["--messages", "50000", "--rounds", "2"],
}
"""Arguments that make the slow ones short, for --quick (figures then only indicative)."""


def rows_of(last_line: str) -> list[dict[str, Any]] | None:
    """The rows a script's last stdout line reports; None if it is not the table's format."""
    try:
        got = json.loads(last_line)
    except ValueError:
        return None
    keys = {"figure", "anchor", "value", "ratio", "target", "pass"}
    if not isinstance(got, dict) or not isinstance(got.get("rows"), list):
        return None
    rows = got["rows"]
    if not all(isinstance(r, dict) and keys <= r.keys() for r in rows):
        return None
    return rows


def run(script: Path, extra: list[str]) -> tuple[int, str]:
    """Run ``script``, passing its output through; (exit code, its last non-empty stdout line)."""
    last = ""
    with subprocess.Popen([sys.executable, str(script), *extra], stdout=subprocess.PIPE,
                          text=True, bufsize=1) as p:  # fmt: skip
        assert p.stdout is not None
        for line in p.stdout:
            sys.stdout.write(line)
            sys.stdout.flush()
            if line.strip():
                last = line.strip()
    return p.returncode, last


def _cell(v: Any) -> str:
    if isinstance(v, bool):
        return "pass" if v else "FAIL"
    if isinstance(v, float):
        return f"{v:.3f}"
    return str(v)


def table(reported: dict[str, list[dict[str, Any]] | None]) -> str:
    """The one table: a row per figure, "not reported" for a script that gave none."""
    head = ["figure", "anchor", "value", "ratio", "target", "pass/fail"]
    lines: list[list[str]] = []
    for name, rows in reported.items():
        if rows is None:
            lines.append([f"bench_{name}.py", "-", "not reported", "-", "-", "-"])
            continue
        for r in rows:
            lines.append([_cell(r[k]) for k in ("figure", "anchor", "value", "ratio", "target",
                                                 "pass")])  # fmt: skip
    widths = [max(len(h), *(len(ln[i]) for ln in lines)) if lines else len(h)
              for i, h in enumerate(head)]  # fmt: skip
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    out = [fmt.format(*head), fmt.format(*("-" * w for w in widths))]
    out += [fmt.format(*ln) for ln in lines]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("names", nargs="*", metavar="NAME", help=f"only these, of: {', '.join(ORDER)}")
    ap.add_argument("--quick", action="store_true", help="shorter runs of the slow benchmarks")
    args = ap.parse_args(argv)
    unknown = [n for n in args.names if n not in ORDER]
    if unknown:
        ap.error(f"unknown benchmark(s) {unknown}; expected some of {ORDER}")
    names = args.names or ORDER
    failed: list[str] = []
    reported: dict[str, list[dict[str, Any]] | None] = {}
    t_all = time.monotonic()
    for i, name in enumerate(names, 1):
        script = HERE / f"bench_{name}.py"
        extra = QUICK.get(name, []) if args.quick else []
        print(f"\n=== [{i}/{len(names)}] {script.name} {' '.join(extra)}", flush=True)
        t0 = time.monotonic()
        code, last = run(script, extra)
        print(f"=== {script.name}: exit {code} after {time.monotonic() - t0:.0f} s", flush=True)
        if code != 0:
            failed.append(name)
        if name in ANCHORED:
            reported[name] = rows_of(last) if code == 0 else None
    print(
        f"\n{len(names) - len(failed)} of {len(names)} benchmarks ran in "
        f"{time.monotonic() - t_all:.0f} s" + (f"; FAILED: {', '.join(failed)}" if failed else "")
    )
    if reported:
        ordered = {n: reported[n] for n in ANCHORED if n in reported}
        print("\nEvery figure against its anchor, measured in the same run:\n" + table(ordered))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
