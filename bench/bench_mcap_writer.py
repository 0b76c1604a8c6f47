"""The recorder's MCAP writer against the pinned ``mcap`` library's Writer, in the same run.

Both write the same messages (a VehicleState's CDR payload on one channel, a Wrench's on a
second, alternating) to a file in a temporary folder with the recorder's defaults:
chunks of 1 MiB, zstd. Printed: time per message of each (median of alternating rounds), their
ratio private / library, and each file read back with the stock reader (every message there).
``mcap.writer.Writer`` is the anchor. The private writer exists for crash safety (the file
ends at a record boundary after a kill at any byte, see recordings/mcap_writer.py), which the
library's writer does not give; this bench says what that costs or saves per message. The last
stdout line is the figure as JSON (bench/run_all.py's format).

Usage: ``.venv/bin/python bench/bench_mcap_writer.py [--messages N] [--rounds R]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from interfaces.messages import VehicleState, Wrench
from recordings.mcap_writer import McapWriter

STATE = VehicleState(stamp_ns=1, eta=[0.1, 0.2, 0.3, 1, 0, 0, 0], nu=[0.0] * 6).to_bytes()
WRENCH = Wrench(stamp_ns=1, tau=[1.0] * 6).to_bytes()
CHUNK = 1 << 20


def write_library(path: Path, n: int) -> float:
    with path.open("wb") as f:
        t0 = time.perf_counter()
        w = Writer(f, chunk_size=CHUNK, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="bench")
        sid = w.register_schema("s", "ros2msg", b"")
        ids = (w.register_channel("state", "cdr", sid), w.register_channel("wrench", "cdr", sid))
        for k in range(n):
            t = 1_000_000 * k
            w.add_message(ids[k & 1], log_time=t, data=WRENCH if k & 1 else STATE,
                          publish_time=t, sequence=k)  # fmt: skip
        w.finish()
        return time.perf_counter() - t0


def write_private(path: Path, n: int) -> float:
    with path.open("wb", buffering=0) as f:
        t0 = time.perf_counter()
        w = McapWriter(f, chunk_size=CHUNK, compression="zstd")
        w.start(profile="ros2", library="bench")
        sid = w.register_schema("s", "ros2msg", b"")
        ids = (w.register_channel("state", "cdr", sid, {}),
               w.register_channel("wrench", "cdr", sid, {}))  # fmt: skip
        for k in range(n):
            t = 1_000_000 * k
            w.add_message(ids[k & 1], t, WRENCH if k & 1 else STATE, t, k)
        w.finish()
        return time.perf_counter() - t0


def count(path: Path) -> int:
    with path.open("rb") as f:
        return sum(1 for _ in make_reader(f).iter_messages())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--messages", type=int, default=200_000, help="messages per file")
    ap.add_argument("--rounds", type=int, default=5, help="alternating rounds")
    args = ap.parse_args()
    if args.messages < 1 or args.rounds < 1:
        ap.error("--messages and --rounds: expected integers >= 1")
    n = args.messages
    lib_us: list[float] = []
    own_us: list[float] = []
    ratios: list[float] = []
    with tempfile.TemporaryDirectory(prefix="bench-mcap-") as d:
        for r in range(args.rounds):
            lib = write_library(Path(d) / "library.mcap", n) / n * 1e6
            own = write_private(Path(d) / "private.mcap", n) / n * 1e6
            lib_us.append(lib)
            own_us.append(own)
            ratios.append(own / lib)
            print(f"round {r + 1}: mcap Writer {lib:.2f} us/message, recorder's writer "
                  f"{own:.2f} us/message, ratio {own / lib:.3f}", flush=True)  # fmt: skip
        read = {name: count(Path(d) / f"{name}.mcap") for name in ("library", "private")}
    ratio = statistics.median(ratios)
    print(f"{n} messages x {args.rounds} rounds: mcap Writer {statistics.median(lib_us):.2f} "
          f"us/message, recorder's writer {statistics.median(own_us):.2f} us/message; "
          f"recorder's / mcap's = {ratio:.3f} (median of rounds); read back with the stock "
          f"reader: {read['library']} and {read['private']} of {n}")  # fmt: skip
    ok = read["private"] == n and read["library"] == n
    row = {"figure": "recorder's MCAP writer, time per message",
           "anchor": "mcap.writer.Writer, same messages, alternating",
           "value": f"{statistics.median(own_us):.2f} us", "ratio": round(ratio, 3),
           "target": "<= 1 (else the library would do)", "pass": ok and ratio <= 1.0}  # fmt: skip
    print(json.dumps({"rows": [row]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
