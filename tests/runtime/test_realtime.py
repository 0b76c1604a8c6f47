"""runtime.realtime: the flags, and a service whose every thread runs in SCHED_FIFO (read back
from the OS), or says once that it may not and runs as usual."""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from netns_support import Procs, procs

from runtime.realtime import (
    RealtimeSettings,
    add_realtime_arguments,
    cpu_list,
    settings_from_args,
)


@pytest.mark.parametrize(("text", "cpus"), [("0", {0}), ("0,2", {0, 2}), ("1-3", {1, 2, 3}),
                                            ("0, 2-3", {0, 2, 3})])  # fmt: skip
def test_cpu_lists_parse(text: str, cpus: set[int]) -> None:
    assert cpu_list(text) == cpus


@pytest.mark.parametrize("text", ["", "a", "-1", "3-1", "1,,2", "1-"])
def test_bad_cpu_lists_are_refused(text: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError, match="expected a CPU list"):
        cpu_list(text)


@pytest.mark.parametrize("priority", [0, 100, -5])
def test_a_priority_outside_1_99_is_refused(priority: int) -> None:
    with pytest.raises(ValueError, match=f"--rt-priority {priority}: expected 1..99"):
        RealtimeSettings(priority=priority)


def test_cpus_this_process_may_not_use_are_refused() -> None:
    beyond = max(os.sched_getaffinity(0)) + 1
    with pytest.raises(ValueError, match=f"--cpus {beyond}: this process may use CPUs"):
        RealtimeSettings(cpus=frozenset({beyond}))


def test_the_flags_give_the_settings_and_back() -> None:
    p = argparse.ArgumentParser()
    add_realtime_arguments(p)
    assert settings_from_args(p.parse_args([])) == RealtimeSettings()
    rt = settings_from_args(p.parse_args(["--rt-priority", "20", "--cpus", "0"]))
    assert rt == RealtimeSettings(priority=20, cpus=frozenset({0}))
    assert settings_from_args(p.parse_args(rt.args())) == rt


@pytest.fixture
def ps(tmp_path: Path) -> Iterator[Procs]:
    with procs(tmp_path) as p:
        yield p


def _fifo_permitted() -> bool:
    chrt = shutil.which("chrt")
    return chrt is not None and subprocess.run([chrt, "-f", "1", "true"],
                                               capture_output=True).returncode == 0  # fmt: skip


def _threads(pid: int) -> list[int]:
    return [int(p.name) for p in Path(f"/proc/{pid}/task").iterdir()]


@pytest.mark.integration
@pytest.mark.skipif(not _fifo_permitted(), reason="SCHED_FIFO is not permitted on this machine")
def test_rt_priority_puts_every_thread_of_the_service_in_sched_fifo(ps: Procs) -> None:
    cpu = min(os.sched_getaffinity(0))
    svc = ps.module("dp-service", "dp_service", "--namespace", "hil/rt", "--rt-priority", "7",
                    "--cpus", str(cpu))  # fmt: skip
    svc.wait_line(r"real-time: SCHED_FIFO priority 7 on \d+ threads, memory locked, CPUs")
    svc.wait_line("controller up on hil/rt")
    pid = svc.proc.pid
    threads = _threads(pid)
    assert len(threads) > 2  # Zenoh's threads too
    for tid in threads:
        assert os.sched_getscheduler(tid) == os.SCHED_FIFO, tid
        assert os.sched_getparam(tid).sched_priority == 7
        assert os.sched_getaffinity(tid) == {cpu}
    status = Path(f"/proc/{pid}/status").read_text()
    locked_kb = int(next(ln.split()[1] for ln in status.splitlines() if ln.startswith("VmLck:")))
    assert locked_kb > 0
    svc.signal(signal.SIGINT)
    assert svc.proc.wait(10) == 0


@pytest.mark.integration
@pytest.mark.skipif(shutil.which("setpriv") is None, reason="setpriv (util-linux) is not installed")
def test_without_the_privilege_it_says_so_once_and_runs_as_usual(ps: Procs) -> None:
    import sys

    svc = ps.start("dp-service", ["setpriv", "--bounding-set=-sys_nice", sys.executable, "-m",
                                  "dp_service", "--namespace", "hil/rt", "--rt-priority",
                                  "7"])  # fmt: skip
    svc.wait_line(r"--rt-priority 7: not permitted \(needs CAP_SYS_NICE")
    svc.wait_line("controller up on hil/rt")
    for tid in _threads(svc.proc.pid):
        assert os.sched_getscheduler(tid) == os.SCHED_OTHER
    svc.signal(signal.SIGINT)
    assert svc.proc.wait(10) == 0


@pytest.mark.skipif(not _fifo_permitted(), reason="SCHED_FIFO is not permitted on this machine")
def test_the_clock_sleeps_to_the_deadline_in_sched_fifo_too() -> None:
    import threading
    import time

    from runtime.clock import MonotonicClock

    got: list[int] = []

    def in_fifo() -> None:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        clock, stop = MonotonicClock(), threading.Event()
        for dt_ns in (1_000_000, 250_000, 60_000):
            t = time.monotonic_ns() + dt_ns
            assert not clock.sleep_until(t, stop)
            got.append(time.monotonic_ns() - t)
        stop.set()
        got.append(int(clock.sleep_until(time.monotonic_ns() + 10**9, stop)))

    t = threading.Thread(target=in_fifo)
    t.start()
    t.join(30)
    assert len(got) == 4 and min(got[:3]) >= 0 and got[3] == 1
