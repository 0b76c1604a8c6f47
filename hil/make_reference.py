"""Re-record the reference recordings in ``recordings/reference/`` on purpose.

``python -m hil.make_reference [NAME ...]`` runs each built-in scenario (default:
pitch90, schedule 48 s, current 20 s) as ``hil run`` does, lockstep, in the default
namespace, with the recorder writing ``recordings/reference/NAME.mcap``. The test suite
replays every file there and fails on any wrench difference above 1e-9 relative; after a
deliberate change of the control law, look at ``hil replay`` on the old file to see what
changed, re-record, and commit the new files together with the change.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Final

import recordings

__all__ = ["DURATIONS", "REFERENCE_DIR", "REFERENCE_SCENARIOS", "main"]

REFERENCE_DIR: Final = Path(recordings.__file__).resolve().parent / "reference"
REFERENCE_SCENARIOS: Final = ("pitch90", "schedule", "current")
DURATIONS: Final = {"schedule": 48.0, "current": 20.0}
"""Shortened runs (s) that keep the three files near 3 MB together: the schedule up to 3 s past
its last step, the current case until the disturbance estimate has taken up the drag."""


def main(argv: Sequence[str] | None = None) -> int:
    """Record each named scenario into ``REFERENCE_DIR/NAME.mcap``; exit 1 if one fails."""
    import dataclasses

    from hil.run import RunFailed, RunOptions, run_scenario
    from physics.scenario import load_scenario

    p = argparse.ArgumentParser(prog="python -m hil.make_reference", description=__doc__)
    p.add_argument(
        "names",
        nargs="*",
        default=list(REFERENCE_SCENARIOS),
        help=f"scenarios to record (default: {' '.join(REFERENCE_SCENARIOS)})",
    )
    p.add_argument("--dir", type=Path, default=REFERENCE_DIR, help="where to write them")
    args = p.parse_args(argv)
    args.dir.mkdir(parents=True, exist_ok=True)
    failed = 0
    with tempfile.TemporaryDirectory(prefix="dp-hil-reference-") as logs:
        for name in args.names:
            out = args.dir / f"{name}.mcap"
            opts = RunOptions(port=0, log_dir=Path(logs), recording=out)
            sc = load_scenario(name)
            if name in DURATIONS:
                sc = dataclasses.replace(sc, duration=DURATIONS[name])
            try:
                res = run_scenario(sc, opts)
            except RunFailed as e:
                print(f"{name}: FAILED: {e}", file=sys.stderr)
                failed += 1
                continue
            if res.recorder_error:
                print(f"{name}: recording FAILED: {res.recorder_error}", file=sys.stderr)
                failed += 1
                continue
            print(f"{name}: {len(res.t)} states -> {out} ({out.stat().st_size / 1e6:.2f} MB)")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
