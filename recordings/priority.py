"""Process and thread priority (Linux: nice is per thread) for the recorder's threads."""

from __future__ import annotations

import logging
import os
from pathlib import Path

__all__ = ["lower_priority", "renice"]

log = logging.getLogger("recorder")


def lower_priority(n: int) -> None:
    """Make every thread of this process ``n`` steps nicer (Linux sets nice per thread)."""
    task = Path("/proc/self/task")
    tids = [int(t.name) for t in task.iterdir()] if task.is_dir() else [os.getpid()]
    for tid in tids:
        renice(tid, n, f"thread {tid}")


def renice(tid: int, n: int, what: str) -> None:
    """``tid`` ``n`` steps nicer: a thread id is a process id to setpriority on Linux, so only
    that thread; a warning naming ``what`` if it cannot be done (e.g. the thread just ended)."""
    try:
        os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + n)
    except OSError as e:
        log.warning("cannot lower %s's priority: %s", what, e)
