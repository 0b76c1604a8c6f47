"""Real-time scheduling for a service process: SCHED_FIFO on every thread, memory locked, CPUs.

A HIL loop on Linux is normally run in a real-time scheduling class, so that a busy neighbour
(a compiler, a browser, the recorder) cannot delay a state or a wrench by a time slice.
``--rt-priority N`` puts every thread of the process, Zenoh's included, in SCHED_FIFO at
priority N and locks its memory (``mlockall``), so that no page fault stalls the loop;
``--cpus`` pins the threads to a set of CPUs. Neither is ever on by default. Without the
privilege (CAP_SYS_NICE, or an RLIMIT_RTPRIO of at least N: ``ulimit -r N``, or
``/etc/security/limits.conf``) the process says so once and runs with the normal scheduler.

"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from interfaces.errors import ConfigError

__all__ = ["RealtimeSettings", "add_realtime_arguments", "apply", "cpu_list", "settings_from_args"]

log = logging.getLogger(__name__)

MCL_CURRENT: Final = 1
MCL_FUTURE: Final = 2


@dataclass(frozen=True, slots=True)
class RealtimeSettings:
    """How a process asks to be scheduled.

    Attributes:
        priority: SCHED_FIFO priority, 1..99 (higher runs first); None: the normal scheduler.
        cpus: the CPUs its threads may run on; None: any.
    """

    priority: int | None = None
    cpus: frozenset[int] | None = None

    def __post_init__(self) -> None:
        lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
        if self.priority is not None and not lo <= self.priority <= hi:
            msg = f"--rt-priority {self.priority}: expected {lo}..{hi}"
            raise ValueError(msg)
        if self.cpus is not None:
            usable = os.sched_getaffinity(0)
            if not self.cpus or not self.cpus <= usable:
                msg = (f"--cpus {_cpu_text(self.cpus)}: this process may use CPUs "
                       f"{_cpu_text(usable)} only")  # fmt: skip
                raise ValueError(msg)

    def args(self) -> list[str]:
        """The command-line flags that give these settings (for a child process)."""
        out: list[str] = []
        if self.priority is not None:
            out += ["--rt-priority", str(self.priority)]
        if self.cpus is not None:
            out += ["--cpus", _cpu_text(self.cpus)]
        return out


def cpu_list(text: str) -> frozenset[int]:
    """Parse a CPU list such as ``1``, ``0,2`` or ``0-3`` (argparse type)."""
    cpus: set[int] = set()
    try:
        for part in text.split(","):
            lo, dash, hi = part.strip().partition("-")
            first, last = int(lo), int(hi) if dash else int(lo)
            if first < 0 or last < first:
                raise ValueError
            cpus.update(range(first, last + 1))
    except ValueError:
        msg = f"expected a CPU list such as 1, 0,2 or 0-3, got {text!r}"
        raise argparse.ArgumentTypeError(msg) from None
    return frozenset(cpus)


def add_realtime_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--rt-priority`` and ``--cpus``."""
    g = parser.add_argument_group("real-time scheduling (Linux; off by default)")
    g.add_argument("--rt-priority", type=int, default=None, metavar="N",
                   help="run every thread in SCHED_FIFO at priority N (1-99) with memory locked; "
                        "needs CAP_SYS_NICE or `ulimit -r N`, else it says so and runs as "
                        "usual")  # fmt: skip
    g.add_argument(
        "--cpus",
        type=cpu_list,
        default=None,
        metavar="LIST",
        help="pin every thread to these CPUs, e.g. 1 or 0-1",
    )


def settings_from_args(args: argparse.Namespace) -> RealtimeSettings:
    """The settings the flags of ``add_realtime_arguments`` give; ConfigError if out of range."""
    try:
        return RealtimeSettings(priority=args.rt_priority, cpus=args.cpus)
    except ValueError as e:
        raise ConfigError(str(e)) from None


def apply(settings: RealtimeSettings) -> None:
    """Put every thread of this process in the class and on the CPUs ``settings`` ask for, and
    lock its memory; a warning, and the threads left as they are, if the class is not permitted.

    Called once the Zenoh session is open: its threads exist then, and the ones it starts later
    inherit the class and the CPUs of the thread that starts them.
    """
    if settings.cpus is not None:
        for tid in _threads():
            with contextlib.suppress(ProcessLookupError):  # the thread ended meanwhile
                os.sched_setaffinity(tid, settings.cpus)
    if settings.priority is None:
        return
    param = os.sched_param(settings.priority)
    threads = _threads()
    for tid in threads:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
        except PermissionError:
            log.warning("--rt-priority %d: not permitted (needs CAP_SYS_NICE or an RLIMIT_RTPRIO "
                        "of %d or more, e.g. `ulimit -r %d`); running with the normal scheduler",
                        settings.priority, settings.priority, settings.priority)  # fmt: skip
            return
        except ProcessLookupError:
            continue
    libc = ctypes.CDLL(None, use_errno=True)
    locked = libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0
    if not locked:
        log.warning("--rt-priority: memory not locked (mlockall: %s); page faults may delay "
                    "the loop", os.strerror(ctypes.get_errno()))  # fmt: skip
    log.info("real-time: SCHED_FIFO priority %d on %d threads%s%s", settings.priority,
             len(threads), ", memory locked" if locked else "",
             f", CPUs {_cpu_text(settings.cpus)}" if settings.cpus else "")  # fmt: skip


def _threads() -> list[int]:
    return [int(p.name) for p in Path("/proc/self/task").iterdir()]


def _cpu_text(cpus: frozenset[int] | set[int]) -> str:
    return ",".join(str(c) for c in sorted(cpus))
