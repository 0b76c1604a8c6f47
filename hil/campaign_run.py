"""Running a campaign: one run (in process, or as a lockstep ``hil run``), a local process pool,
a Dask cluster, and the progress line.

A run is a pure function of (campaign, run index): ``run_task`` draws its inputs, runs it and
scores it, in whichever process it lands. The local pool gives each worker one run at a time, so
a worker that dies is known with the run it had; that run is reported and given to a new
worker (at most ``MAX_ATTEMPTS`` times). Ctrl-C stops handing out runs and waits for the ones
in flight (a second Ctrl-C stops those too); what finished is kept.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import math
import multiprocessing as mp
import os
import signal
import tempfile
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any, Final, TextIO

import numpy as np

from dp_service.configs import load_controller_config
from dp_service.controller import ControllerConfig
from hil.campaign import Campaign, Draw, dump_toml
from interfaces.errors import ConfigError, load_toml
from physics.quaternion import euler_from_quat
from physics.scenario import Scenario
from physics.vehicle import VehicleParams, vehicle_path

__all__ = [
    "MAX_ATTEMPTS",
    "Outcome",
    "Progress",
    "RunTask",
    "plant_of",
    "run_campaign",
    "run_task",
]

MAX_ATTEMPTS: Final = 3
"""How often a run is started in a fresh worker after the worker running it died; then it is
recorded as failed with the reason."""


@dataclass(frozen=True, slots=True)
class RunTask:
    """One run to do: the campaign, its index, and how.

    Attributes:
        separate_processes: as a lockstep ``hil run`` (plant-service and dp-service over Zenoh
            on a free loopback port, its own namespace) instead of in process.
        record_failure: if the run fails, record it (a lockstep ``hil run`` with the recorder)
            and return the MCAP file's bytes.
    """

    campaign: Campaign
    run: int
    separate_processes: bool = False
    record_failure: bool = False


def plant_of(vehicle: str, scale: dict[str, list[float]],
             where: str) -> tuple[VehicleParams, dict[str, Any]]:  # fmt: skip
    """The plant's vehicle with ``[plant_scale]`` factors applied, and its TOML table (shared
    between calls: not to be modified)."""
    p = str(vehicle_path(vehicle))
    if not scale:
        return _vehicle(p)
    data = copy.deepcopy(_vehicle(p)[1])
    rb = data.setdefault("rigid_body", {})
    hd = data.setdefault("hydrodynamics", {})
    for k, f in scale.items():
        if k == "mass":
            rb["m"] = float(rb["m"]) * f[0]
            if "W" in rb:
                rb["W"] = float(rb["W"]) * f[0]
        elif k == "inertia":
            inertia = rb.get("inertia")
            fs = f * 3 if len(f) == 1 else f
            if isinstance(inertia, list) and inertia and isinstance(inertia[0], list):
                rb["inertia"] = [[float(inertia[i][j]) * math.sqrt(fs[i] * fs[j])
                                  for j in range(3)] for i in range(3)]  # fmt: skip
            elif isinstance(inertia, list):
                rb["inertia"] = [float(x) * fs[i] for i, x in enumerate(inertia)]
        else:
            fs = f * 6 if len(f) == 1 else f
            hd[k] = [float(x) * fs[i] for i, x in enumerate(hd.get(k, []))]
    try:
        return VehicleParams.from_dict(data, path=p), data
    except ConfigError as e:
        msg = f"{where}: plant_scale {scale}: the scaled vehicle is invalid: {e}"
        raise ConfigError(msg) from None


@functools.lru_cache(maxsize=16)
def _vehicle(path: str) -> tuple[VehicleParams, dict[str, Any]]:
    """A vehicle file, read once per process: a run of a few periods would otherwise spend most
    of its time parsing TOML (VehicleParams is frozen; callers copy the table)."""
    data = load_toml(path, "vehicle file")
    return VehicleParams.from_dict(data, path=path), data


@functools.lru_cache(maxsize=16)
def _controller(name_or_path: str) -> ControllerConfig:
    """A controller config, read once per process (frozen), as ``_vehicle``."""
    return load_controller_config(name_or_path)


def _materialise(camp: Campaign, draw: Draw,
                 folder: Path | None) -> tuple[Scenario, Scenario, VehicleParams]:  # fmt: skip
    """The drawn scenario, the one to run and the plant; with ``folder``, a scaled vehicle is
    written there and the scenario to run refers to it (for runs as separate processes)."""
    drawn = sc = camp.scenario_of(draw)
    plant, vdata = plant_of(sc.vehicle, draw.plant_scale, camp.path)
    if draw.plant_scale and folder is not None:
        vfile = folder / f"run-{draw.run:06d}-vehicle.toml"
        vfile.write_text(dump_toml(vdata))
        data = dict(draw.scenario, vehicle=str(vfile))
        sc = Scenario.from_dict(data, path=camp.base_path)
    return drawn, sc, plant


def _derived(sc: Scenario) -> dict[str, Any]:
    """What the summary and the figure plot the outcome against."""
    goal = sc.setpoints[-1].eta_d
    roll, pitch, yaw = (math.degrees(a) for a in euler_from_quat(goal[3:]))
    return {
        "goal_distance_m": float(np.linalg.norm(goal[:3] - sc.eta0[:3])),
        "goal_roll_deg": roll, "goal_pitch_deg": pitch, "goal_yaw_deg": yaw,
        "current_speed_m_s": float(np.linalg.norm(sc.current)),
        "current_direction_deg": math.degrees(math.atan2(sc.current[1], sc.current[0])),
        "vehicle": Path(sc.vehicle).stem,
    }  # fmt: skip


def _flat(values: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in values.items():
        if isinstance(v, list) and all(isinstance(x, int | float) for x in v):
            for i, x in enumerate(v):
                out[f"draw.{k}.{i}"] = float(x)
        elif isinstance(v, int | float) and not isinstance(v, bool):
            out[f"draw.{k}"] = float(v)
        else:
            out[f"draw.{k}"] = repr(v) if not isinstance(v, str) else v
    return out


METRIC_COLUMNS: Final = ("position_settling_s", "attitude_settling_s", "final_position_error_m",
                         "final_attitude_error_deg", "max_position_error_m",
                         "max_attitude_error_deg", "saturation_s")  # fmt: skip
"""The per-run results that must be identical, value for value, on any worker."""


def _score(camp: Campaign, metrics: Any, saturation_s: float) -> dict[str, Any]:
    settle = (metrics.position_settling_s, metrics.attitude_settling_s)
    limit = camp.time_limit_s
    passed = metrics.finite and all(s is not None and (limit is None or s <= limit) for s in settle)
    return {
        "pass": bool(passed),
        "position_settling_s": math.nan if settle[0] is None else settle[0],
        "attitude_settling_s": math.nan if settle[1] is None else settle[1],
        "final_position_error_m": metrics.final_position_error_m,
        "final_attitude_error_deg": metrics.final_attitude_error_deg,
        "max_position_error_m": metrics.max_position_error_m,
        "max_attitude_error_deg": metrics.max_attitude_error_deg,
        "saturation_s": saturation_s,
    }


def _run_separate(sc: Scenario, run: int, folder: Path, recording: Path | None) -> Any:
    from hil.run import RunOptions, run_scenario

    ns = f"campaign/p{os.getpid()}/r{run}"
    # two services start per run, several runs at once: on a loaded machine that takes a while
    return run_scenario(
        sc,
        RunOptions(
            port=0, namespace=ns, log_dir=folder, recording=recording, startup_timeout=120.0
        ),
    )


def run_task(task: RunTask) -> dict[str, Any]:
    """Draw, run and score one run; a row of the results table (``error`` says why a run could
    not be done). With ``record_failure`` a failed run's MCAP bytes are under ``"_mcap"``."""
    camp, run = task.campaign, task.run
    draw = camp.draw(run)
    row: dict[str, Any] = {"run": run, "pass": False, "error": "", "wall_s": math.nan,
                           **dict.fromkeys(METRIC_COLUMNS, math.nan)}  # fmt: skip
    row.update(_flat(draw.values))
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="dp-hil-campaign-") as tmp:
        folder = Path(tmp)
        try:
            drawn, sc, plant = _materialise(camp, draw, folder if (
                task.separate_processes or task.record_failure) else None)  # fmt: skip
            row.update(_derived(drawn))
            mcap = folder / f"run-{run:06d}.mcap"
            if task.separate_processes:
                res = _run_separate(sc, run, folder, mcap if task.record_failure else None)
                if res.recorder_error:
                    row["error"] = f"recording failed: {res.recorder_error.splitlines()[0]}"
                row.update(_score(camp, res.metrics(), math.nan))
            else:
                from hil.sim import simulate

                sim = simulate(sc, plant=plant, controller=_controller(sc.controller))
                row.update(_score(camp, sim.metrics(), float(sim.saturated.sum()) / sc.rate_hz))
                if task.record_failure and not row["pass"]:
                    res = _run_separate(sc, run, folder, mcap)
                    if res.recorder_error:
                        row["error"] = f"recording failed: {res.recorder_error.splitlines()[0]}"
            if task.record_failure and not row["pass"] and mcap.exists():
                row["_mcap"] = mcap.read_bytes()
        except Exception as e:  # a run that cannot be done is a row saying why, not a lost run
            row["error"] = f"{type(e).__name__}: {e}".splitlines()[0][:500]
            frames = traceback.extract_tb(e.__traceback__)
            if frames and not isinstance(e, ConfigError):
                row["error"] += f" (at {Path(frames[-1].filename).name}:{frames[-1].lineno})"
    row["wall_s"] = time.perf_counter() - t0
    return row


@dataclass(slots=True)
class Outcome:
    """What a campaign produced: the rows that finished (any order), and what happened."""

    rows: list[dict[str, Any]] = field(default_factory=list)
    interrupted: bool = False
    worker_deaths: list[str] = field(default_factory=list)
    wall_s: float = 0.0


class Progress:
    """Runs done, passes, failures, rate and time left, on one line (redrawn on a terminal,
    every few seconds otherwise); ``note`` prints an event on its own line."""

    def __init__(self, total: int, out: TextIO | None, workers: str) -> None:
        self.total = total
        self.out = out
        self.workers = workers
        self.done = self.passed = 0
        self.t0 = time.monotonic()
        self._last = 0.0
        self._tty = out is not None and out.isatty()

    def add(self, row: dict[str, Any]) -> None:
        self.done += 1
        self.passed += bool(row["pass"])
        self.show()

    def line(self) -> str:
        elapsed = time.monotonic() - self.t0
        rate = self.done / elapsed if elapsed > 0 else 0.0
        left = (self.total - self.done) / rate if rate > 0 else math.inf
        left_s = "?" if math.isinf(left) else f"{left:.0f} s"
        return (f"  [{self.done}/{self.total}] {self.passed} passed, {self.done - self.passed} "
                f"failed; {rate:.2f} runs/s on {self.workers}; {left_s} left")  # fmt: skip

    def show(self, force: bool = False) -> None:
        if self.out is None:
            return
        now = time.monotonic()
        if not force and now - self._last < (0.5 if self._tty else 5.0) and self.done < self.total:
            return
        self._last = now
        self.out.write(("\r" + self.line()) if self._tty else (self.line() + "\n"))
        self.out.flush()

    def note(self, text: str) -> None:
        if self.out is not None:
            self.out.write(("\n" if self._tty else "") + text + "\n")
            self.out.flush()

    def close(self) -> None:
        if self._tty and self.out is not None:
            self.show(force=True)
            self.out.write("\n")


def _worker_main(conn: Connection) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when to stop
    while True:
        task = conn.recv()
        if task is None:
            return
        conn.send(run_task(task))


@dataclass(slots=True)
class _Worker:
    proc: Any
    conn: Connection
    task: RunTask | None = None


class LocalPool:
    """``n`` worker processes, each given one run at a time."""

    def __init__(self, n: int) -> None:
        method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
        self._ctx: Any = mp.get_context(method)
        self.workers: list[_Worker] = [self._start() for _ in range(n)]

    def _start(self) -> _Worker:
        parent, child = self._ctx.Pipe()
        proc = self._ctx.Process(target=_worker_main, args=(child,), daemon=True)
        proc.start()
        child.close()
        return _Worker(proc, parent)

    def pids(self) -> list[int]:
        """The workers' process ids (a test kills one)."""
        return [int(w.proc.pid) for w in self.workers]

    def run(self, tasks: list[RunTask], on_row: Callable[[dict[str, Any]], None],
            progress: Progress, stopping: Callable[[], bool]) -> list[str]:  # fmt: skip
        """Run ``tasks``; each finished row goes to ``on_row``. Returns the worker deaths."""
        queue = list(reversed(tasks))
        attempts: dict[int, int] = {}
        deaths: list[str] = []
        while True:
            stop = stopping()
            for w in self.workers:
                if w.task is None and queue and not stop:
                    w.task = queue.pop()
                    # a worker that died idle fails here or shows below as dying with this run
                    with contextlib.suppress(OSError):
                        w.conn.send(w.task)
            busy = [w for w in self.workers if w.task is not None]
            if not busy:
                return deaths
            ready = wait([w.conn for w in busy] + [w.proc.sentinel for w in busy], timeout=0.5)
            for i, w in enumerate(self.workers):
                if w.task is None:
                    continue
                if w.conn in ready:
                    try:
                        row = w.conn.recv()
                    except (EOFError, OSError):
                        row = None
                    if row is not None:
                        w.task = None
                        on_row(row)
                        continue
                if w.proc.sentinel in ready or not w.proc.is_alive():
                    w.proc.join(1.0)
                    task = w.task
                    assert task is not None
                    n = attempts[task.run] = attempts.get(task.run, 0) + 1
                    code = w.proc.exitcode
                    how = f"signal {-code}" if code is not None and code < 0 else f"code {code}"
                    text = f"  worker {w.proc.pid} died ({how}) during run {task.run}"
                    w.conn.close()
                    self.workers[i] = self._start()
                    if n < MAX_ATTEMPTS:
                        queue.append(task)
                        text += f": running it again (attempt {n + 1} of {MAX_ATTEMPTS})"
                    else:
                        on_row(_crashed_row(task, text.strip()))
                        text += f": {MAX_ATTEMPTS} workers died on it, recorded as failed"
                    deaths.append(text.strip())
                    progress.note(text)

    def close(self, kill: bool = False) -> None:
        for w in self.workers:
            if kill and w.proc.is_alive():
                w.proc.kill()
            else:
                with contextlib.suppress(OSError, BrokenPipeError):
                    w.conn.send(None)
        for w in self.workers:
            w.proc.join(5.0)
            if w.proc.is_alive():
                w.proc.kill()
                w.proc.join()
            w.conn.close()


def _crashed_row(task: RunTask, why: str) -> dict[str, Any]:
    row = {"run": task.run, "pass": False, "error": why, "wall_s": math.nan,
           **dict.fromkeys(METRIC_COLUMNS, math.nan)}  # fmt: skip
    row.update(_flat(task.campaign.draw(task.run).values))
    return row


class _CtrlC:
    """SIGINT while a local campaign runs (in the main thread, where the default handler is
    set): the first asks for no new runs (``count``), the second raises KeyboardInterrupt.

    A flag and not an exception, so that the first Ctrl-C cannot land in the middle of a
    result being stored or in a finalizer that would swallow it."""

    def __init__(self) -> None:
        self.count = 0
        self._old: Any = None

    def __enter__(self) -> _CtrlC:
        if (threading.current_thread() is threading.main_thread()
                and signal.getsignal(signal.SIGINT) is signal.default_int_handler):  # fmt: skip
            self._old = signal.signal(signal.SIGINT, self._on_sigint)
        return self

    def _on_sigint(self, signum: int, frame: Any) -> None:
        self.count += 1
        if self.count > 1:
            raise KeyboardInterrupt

    def __exit__(self, *exc: object) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


def run_campaign(camp: Campaign, *, workers: int = 1, scheduler: str | None = None,
                 separate_processes: bool = False, record_failures: bool = False,
                 progress_out: TextIO | None = None,
                 on_pool: Callable[[LocalPool], None] | None = None,
                 runs: list[int] | None = None) -> Outcome:  # fmt: skip
    """Run every run of ``camp`` (or the indices ``runs``): in this process for ``workers`` 1
    without a scheduler, else on a local pool of ``workers`` processes, or on the Dask
    scheduler at ``scheduler`` (tcp://HOST:PORT). ``on_pool`` gets the local pool once it is up.
    """
    indices = list(range(camp.runs)) if runs is None else runs
    tasks = [RunTask(camp, i, separate_processes, record_failures) for i in indices]
    where = f"Dask at {scheduler}" if scheduler else f"{workers} worker{'s' if workers > 1 else ''}"
    progress = Progress(len(tasks), progress_out, where)
    out = Outcome()
    t0 = time.monotonic()
    stop = {"requested": False}

    def on_row(row: dict[str, Any]) -> None:
        out.rows.append(row)
        progress.add(row)

    try:
        if scheduler:
            _run_dask(scheduler, tasks, on_row, progress, stop)
        else:
            with _CtrlC() as ctrl_c:
                _run_local(tasks, workers, on_row, progress, on_pool, ctrl_c, out)
    except KeyboardInterrupt:
        out.interrupted = True
    out.interrupted = out.interrupted or stop["requested"]
    progress.close()
    out.wall_s = time.monotonic() - t0
    return out


def _run_local(tasks: list[RunTask], workers: int, on_row: Callable[[dict[str, Any]], None],
               progress: Progress, on_pool: Callable[[LocalPool], None] | None, ctrl_c: _CtrlC,
               out: Outcome) -> None:  # fmt: skip
    """In this process (``workers`` <= 1) or on a local pool; the first Ctrl-C stops new runs."""
    pool: LocalPool | None = None

    def stopping() -> bool:
        if ctrl_c.count and not out.interrupted:
            out.interrupted = True
            if pool is None:  # seen between runs: the one it came during has finished
                progress.note("  Ctrl-C: no new runs")
            else:
                in_flight = sum(w.task is not None for w in pool.workers)
                if in_flight:
                    progress.note(f"  Ctrl-C: no new runs; waiting for the {in_flight} in flight "
                                  "(Ctrl-C again to stop them too)")  # fmt: skip
                else:  # those in flight all finished before it was seen
                    progress.note("  Ctrl-C: no new runs (none in flight)")
        return out.interrupted

    if workers <= 1:
        for t in tasks:
            if stopping():
                return
            on_row(run_task(t))
        stopping()  # a Ctrl-C during the last run
        return
    pool = LocalPool(min(workers, len(tasks)))
    try:
        if on_pool is not None:
            on_pool(pool)
        try:
            out.worker_deaths = pool.run(tasks, on_row, progress, stopping)
        except KeyboardInterrupt:
            pool.close(kill=True)
            raise
    finally:
        pool.close()


def _run_dask(address: str, tasks: list[RunTask], on_row: Callable[[dict[str, Any]], None],
              progress: Progress, stop: dict[str, bool]) -> None:  # fmt: skip
    """Each run a Dask task; a worker that dies has its tasks rescheduled by the scheduler."""
    try:
        import distributed
    except ImportError:
        msg = "--scheduler: dask and distributed are not installed (pip install 'dp-hil[cluster]')"
        raise ConfigError(msg) from None
    dist: Any = distributed  # untyped
    try:
        client = dist.Client(address, timeout=30, set_as_default=False)
    except (OSError, TimeoutError) as e:
        msg = f"--scheduler {address}: cannot connect: {e}"
        raise ConfigError(msg) from None
    try:
        token = f"{os.getpid()}-{time.time_ns()}"
        futures = [client.submit(run_task, t, key=f"dp-hil-run-{token}-{t.run}", pure=False)
                   for t in tasks]  # fmt: skip
        by_key = {f.key: t for f, t in zip(futures, tasks, strict=True)}
        try:
            with client.as_current():
                done = dist.as_completed(futures)
            for fut in done:
                try:
                    row = fut.result()
                except Exception as e:  # KilledWorker after repeated deaths, and the like
                    row = _crashed_row(by_key[fut.key], f"{type(e).__name__}: {e}"[:500])
                on_row(row)
        except KeyboardInterrupt:
            stop["requested"] = True
            progress.note("  Ctrl-C: cancelling the runs not finished")
            client.cancel(futures)
    finally:
        client.close()


def default_workers() -> int:
    """All cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1
