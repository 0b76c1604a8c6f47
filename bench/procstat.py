"""CPU time of a process and of each of its threads, from the kernel's own counters (/proc).

utime + stime of /proc/PID/stat (the whole thread group) and of /proc/PID/task/TID/stat (one
thread), in seconds; a zombie's stat still holds its final times. Linux only.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def _fields(stat: str) -> tuple[str, list[str]]:
    """(comm, the fields after it) of a stat line: comm may hold spaces and parentheses."""
    lo, hi = stat.index("("), stat.rindex(")")
    return stat[lo + 1 : hi], stat[hi + 2 :].split()


def cpu_s(pid: int) -> float:
    """User + system CPU time of process ``pid`` (all its threads, ended ones included), s."""
    _, f = _fields(Path(f"/proc/{pid}/stat").read_text())
    return (int(f[11]) + int(f[12])) * TICK_S  # utime, stime: fields 14 and 15 of stat(5)


@dataclass(frozen=True, slots=True)
class ThreadCpu:
    """One thread: its name, scheduling policy (0 normal, 1 FIFO) and CPU time so far."""

    tid: int
    name: str
    policy: int
    cpu_s: float


def threads(pid: int) -> dict[int, ThreadCpu]:
    """Every live thread of ``pid``."""
    out: dict[int, ThreadCpu] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            name, f = _fields((task / "stat").read_text())
        except (FileNotFoundError, ProcessLookupError):
            continue
        tid = int(task.name)
        out[tid] = ThreadCpu(tid, name, int(f[38]), (int(f[11]) + int(f[12])) * TICK_S)
    return out


def thread_deltas(before: dict[int, ThreadCpu], after: dict[int, ThreadCpu]
                  ) -> list[tuple[ThreadCpu, float]]:  # fmt: skip
    """Each thread of ``after`` with the CPU it used since ``before``, busiest first."""
    rows = [(t, t.cpu_s - (before[tid].cpu_s if tid in before else 0.0))
            for tid, t in after.items()]  # fmt: skip
    return sorted(rows, key=lambda r: -r[1])


class BusyLoad:
    """``n`` background processes that spin on the CPU for at most ``seconds`` (they end on
    their own then; ``stop`` ends them sooner)."""

    def __init__(self, n: int, seconds: float) -> None:
        code = f"import time\nt = time.monotonic() + {seconds!r}\nwhile time.monotonic() < t: pass"
        self.procs = [subprocess.Popen([sys.executable, "-c", code]) for _ in range(n)]
        time.sleep(0.2)  # under way before the measurement starts

    def stop(self) -> None:
        for p in self.procs:
            p.kill()
        for p in self.procs:
            p.wait(10)

    def __enter__(self) -> BusyLoad:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
