"""hil campaign on a real Dask cluster: a scheduler and two workers as processes on loopback.

The cluster gives the same table as the local pool, value for value, and a worker killed while
it runs a task loses no run (the scheduler gives its tasks to the other worker).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from support import deadline

from hil.campaign import load_campaign
from hil.campaign_run import run_campaign
from runtime.session import free_tcp_port

distributed = pytest.importorskip("distributed")

pytestmark = pytest.mark.integration

BASE = """\
duration = 1.5
rate_hz = 50.0

[[setpoints]]
t = 0.0
position = [0.0, 0.0, 0.0]
"""

CAMPAIGN = """\
scenario = "tiny.toml"
runs = 8
seed = 11

[criteria]
position_m = 0.2
time_limit_s = 1.2

[vary]
"setpoints.0.position" = { uniform = [[-0.5, 0.5], [-0.5, 0.5], [0.0, 0.5]] }
"setpoints.0.rpy_deg" = { uniform = [[-10.0, 10.0], [-30.0, 30.0], [-180.0, 180.0]] }

[plant_scale]
quadratic_damping = [0.8, 1.2]
"""


@dataclass
class Cluster:
    address: str
    workers: dict[str, subprocess.Popen[bytes]]
    """Worker address -> its process."""


def _dask(*args: str, log: Path, cwd: Path) -> subprocess.Popen[bytes]:
    exe = Path(sys.executable).parent / "dask"
    with log.open("wb") as f:
        return subprocess.Popen([str(exe), *args], stdout=f, stderr=subprocess.STDOUT, cwd=cwd,
                                stdin=subprocess.DEVNULL)  # fmt: skip


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("campaign-dask")
    (d / "tiny.toml").write_text(BASE)
    (d / "c.toml").write_text(CAMPAIGN)
    return d


@pytest.fixture(scope="module")
def cluster(folder: Path) -> Iterator[Cluster]:
    port = free_tcp_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [_dask("scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard",
                   log=folder / "scheduler.log", cwd=folder)]  # fmt: skip
    workers: dict[str, subprocess.Popen[bytes]] = {}
    try:
        for i in range(2):
            wport = free_tcp_port()
            p = _dask("worker", address, "--host", "127.0.0.1", "--worker-port", str(wport),
                      "--no-nanny", "--nthreads", "1", "--no-dashboard", "--name", f"w{i}",
                      log=folder / f"worker{i}.log", cwd=folder)  # fmt: skip
            procs.append(p)
            workers[f"tcp://127.0.0.1:{wport}"] = p
        with distributed.Client(address, timeout=deadline(30.0)) as client:
            client.wait_for_workers(2, timeout=deadline(30.0))
        yield Cluster(address, workers)
    finally:
        # the workers first: a worker stopping tells the scheduler, which must still be there
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
            try:
                p.wait(deadline(10.0))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture(scope="module")
def local(folder: Path) -> list[dict[str, Any]]:
    return _comparable(run_campaign(load_campaign(folder / "c.toml"), workers=2).rows)


def _comparable(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: ("nan" if isinstance(v, float) and math.isnan(v) else v)
             for k, v in r.items() if k != "wall_s"}
            for r in sorted(rows, key=lambda r: r["run"])]  # fmt: skip


def test_dask_cluster_gives_the_local_pools_table(cluster: Cluster, folder: Path,
                                                  local: list[dict[str, Any]]) -> None:  # fmt: skip
    out = run_campaign(load_campaign(folder / "c.toml"), scheduler=cluster.address)
    assert not out.interrupted
    rows = _comparable(out.rows)
    assert [r["run"] for r in rows] == list(range(8))
    assert all(r["error"] == "" for r in rows)
    assert rows == local


def test_a_worker_killed_mid_campaign_loses_no_run(
        cluster: Cluster, folder: Path, local: list[dict[str, Any]]) -> None:  # fmt: skip
    camp = load_campaign(folder / "c.toml", runs=24)
    killed: list[str] = []
    victim = next(iter(cluster.workers))

    def kill_when_busy() -> None:
        with distributed.Client(cluster.address, timeout=deadline(30.0)) as observer:
            end = time.monotonic() + deadline(60.0)
            while time.monotonic() < end:
                busy = observer.processing()
                if busy.get(victim):
                    os.kill(cluster.workers[victim].pid, signal.SIGKILL)
                    killed.append(str(busy[victim][0]))
                    return

    watcher = threading.Thread(target=kill_when_busy, daemon=True)
    watcher.start()
    out = run_campaign(camp, scheduler=cluster.address)
    watcher.join(deadline(10.0))
    assert killed, "the victim worker never had a task"
    assert cluster.workers[victim].wait(deadline(10.0)) == -signal.SIGKILL
    rows = _comparable(out.rows)
    assert [r["run"] for r in rows] == list(range(24))
    assert all(r["error"] == "" for r in rows), [r["error"] for r in rows if r["error"]]
    # draws depend on (seed, run) alone: the first 8 are the 8-run campaign's
    assert rows[:8] == local
