"""The HIL loop against raw Zenoh, every figure beside its anchor measured in the same run.

(a) lockstep: plant-service and dp-service as separate processes at 1 kHz with a 1 ms RK4 step
    (one plant step per state, so the loop and its anchor make the same number of round trips)
    against a raw Zenoh ping-pong (bench/raw_zenoh.py: two Python processes, the services'
    session and put settings, a state-sized payload out and a wrench-sized one back), in
    alternating rounds. Figures: the loop rate / the ping-pong's (median of the rounds' ratios;
    target >= 0.9), and the CPU time (user + system of both processes, from /proc, over the
    timed part only) per lockstep step / per round trip (median; target <= 1.25).
(b) realtime at 500 Hz and 1 kHz against a raw paced loop at the same rate (a publisher on the
    same monotonic-clock sleep as the plant's, a Python echo): late periods of each; target:
    ours at most the raw loop's + 0.1 percentage points.
(c) 1 kHz with two busy background processes (bounded, started and stopped here), the loop and
    the raw loop each with and without ``--rt-priority N``; target with it: under 0.1 % late
    and a state-to-wrench p99 under 1 ms.

The last stdout line is the figures as JSON (bench/run_all.py's format).
Usage: ``.venv/bin/python bench/bench_hil_loop.py [--steps N] [--rounds R]
[--realtime-seconds S] [--rt-priority N] [--threads]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench import procstat
from bench.raw_zenoh import STATE_BYTES, WRENCH_BYTES, ping_pong
from physics.scenario import Mode, load_scenario
from runtime.session import free_tcp_port

RAW = Path(__file__).resolve().parent / "raw_zenoh.py"
PROFILER = Path(__file__).resolve().parent / "profile_service.py"
LOOP_START = re.compile(r"controller joined")
LOOP_END = re.compile(r"plant done:")


class _Window:
    """CPU of the services between the plant's 'controller joined' and 'plant done' log lines
    (sampled from /proc as each line arrives), per process and per thread."""

    def __init__(self, pids: dict[str, int]) -> None:
        self.pids = pids
        self.started = threading.Event()
        self.ended = threading.Event()
        self.cpu: dict[str, list[float]] = {n: [] for n in pids}
        self.threads: dict[str, list[dict[int, procstat.ThreadCpu]]] = {n: [] for n in pids}

    def sample(self) -> None:
        for name, pid in self.pids.items():
            try:
                self.threads[name].append(procstat.threads(pid))
                self.cpu[name].append(procstat.cpu_s(pid))
            except (FileNotFoundError, ProcessLookupError):
                pass

    def total(self) -> float | None:
        if not all(len(c) == 2 for c in self.cpu.values()):
            return None
        return sum(c[1] - c[0] for c in self.cpu.values())


def _pump(stream: TextIO, log: TextIO, window: _Window | None) -> None:
    for line in stream:
        log.write(line)
        if window is None:
            continue
        if not window.started.is_set() and LOOP_START.search(line):
            window.sample()
            window.started.set()
        elif window.started.is_set() and not window.ended.is_set() and LOOP_END.search(line):
            window.sample()
            window.ended.set()
    log.close()


def hil_loop(steps: int, rate_hz: float, mode: str, workdir: Path,
             beside: list[str] | None = None, service_args: Sequence[str] = (),
             profile: Path | None = None) -> dict[str, Any]:  # fmt: skip
    """Run plant-service + dp-service directly (no launcher) and return the plant's summary,
    with ``cpu_s`` (both services, user + system, over the loop) and ``threads`` (each
    service's threads: name, policy, CPU over the loop, busiest first).

    ``beside``: a command started with the services, given ``--connect ENDPOINT --namespace NS``
    of the run, and killed when the run ends (bench_flood's flooder). ``service_args``: more
    flags for both services (e.g. ``--rt-priority``). ``profile``: a folder where each service
    writes the cProfile stats of its loop callbacks (bench/profile_service.py)."""
    sc = load_scenario("pitch90")
    sc = dataclasses.replace(sc, duration=steps / rate_hz, rate_hz=rate_hz, path="",
                             mode=Mode(mode))  # fmt: skip
    scen = workdir / f"bench-{mode}-{rate_hz:g}.toml"
    scen.write_text(sc.to_toml())
    port = free_tcp_port()
    ns = f"bench/t{uuid.uuid4().hex[:8]}"
    summary = workdir / f"summary-{mode}-{rate_hz:g}.json"
    env = dict(os.environ, PYTHONUNBUFFERED="1")

    def cmd(module: str) -> list[str]:
        if profile is None:
            return [sys.executable, "-m", module]
        return [sys.executable, str(PROFILER), str(profile / f"{module}.prof"), module]

    common = ["--scenario", str(scen), "--namespace", ns, *service_args]
    pipe = {"stdout": subprocess.PIPE, "stderr": subprocess.STDOUT, "text": True, "env": env}
    ctrl = subprocess.Popen(
        [*cmd("dp_service"), *common, "--listen", f"tcp/127.0.0.1:{port}"], **pipe
    )  # type: ignore[call-overload]
    plant = subprocess.Popen([*cmd("plant_service"), *common, "--connect",
                              f"tcp/127.0.0.1:{port}", "--summary", str(summary)],
                             **pipe)  # type: ignore[call-overload]  # fmt: skip
    window = _Window({"plant": plant.pid, "dp": ctrl.pid})
    pumps = [threading.Thread(target=_pump, args=(p.stdout, open(workdir / f"{n}.log", "w"), w))  # noqa: SIM115
             for p, n, w in ((ctrl, "dp", None), (plant, "plant", window))]  # fmt: skip
    for t in pumps:
        t.start()
    side = None
    if beside is not None:
        side = subprocess.Popen([*beside, "--connect", f"tcp/127.0.0.1:{port}", "--namespace", ns],
                                env=env)  # fmt: skip
    try:
        code = plant.wait(sc.duration * 5 + 120)
    finally:
        if side is not None:
            side.kill()
            side.wait(30)
        ctrl.send_signal(2)
        ctrl.wait(30)
        for t in pumps:
            t.join(30)
    if code != 0:
        msg = f"plant-service exited {code}; see {workdir}"
        raise RuntimeError(msg)
    out: dict[str, Any] = json.loads(summary.read_text())
    out["cpu_s"] = window.total()
    out["threads"] = {n: procstat.thread_deltas(*s) for n, s in window.threads.items()
                      if len(s) == 2}  # fmt: skip
    return out


def raw_paced(rate_hz: float, seconds: float, priority: int | None) -> dict[str, float]:
    """The raw paced loop (bench/raw_zenoh.py) in its own processes."""
    args = [sys.executable, str(RAW), "--paced", str(rate_hz), str(seconds)]
    if priority is not None:
        args.append(str(priority))
    out = subprocess.run(args, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])  # type: ignore[no-any-return]


def _late(s: dict[str, Any]) -> float:
    return 100.0 * s["late_periods"] / s["steps"]


def _rt_line(label: str, s: dict[str, Any]) -> str:
    return (
        f"{label}: {s['steps']} periods, late {s['late_periods']} ({_late(s):.3f} %), "
        f"latency p50 {s['latency_us_p50']:.0f} us, p99 {s['latency_us_p99']:.0f} us"
    )


def _print_threads(label: str, s: dict[str, Any]) -> None:
    for name, rows in s.get("threads", {}).items():
        busy = ", ".join(f"{t.name}[{t.tid}]{' FIFO' if t.policy == 1 else ''} {d:.2f}s"
                         for t, d in rows[:5])  # fmt: skip
        print(f"    {label} {name} threads (CPU over the loop): {busy}")


def _profile(steps: int) -> int:
    import pstats

    work = Path(tempfile.mkdtemp(prefix="dp-hil-profile-"))
    b = hil_loop(steps, 1000.0, "lockstep", work, profile=work)
    print(
        f"lockstep 1 kHz, {b['steps']} steps at {b['rate_hz']:.0f} steps/s under the profiler; "
        f"stats in {work}"
    )
    for module in ("plant_service", "dp_service"):
        print(f"--- {module}: the loop callback's calls, by own time")
        pstats.Stats(str(work / f"{module}.prof")).sort_stats("tottime").print_stats(18)
    return 0


def row(figure: str, anchor: str, value: str, ratio: float | str, target: str,
        ok: bool) -> dict[str, Any]:  # fmt: skip
    """One figure in bench/run_all.py's format."""
    return {"figure": figure, "anchor": anchor, "value": value, "ratio": ratio,
            "target": target, "pass": ok}  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--steps", type=int, default=20_000, help="round trips and lockstep states per round of (a)"
    )
    ap.add_argument("--rounds", type=int, default=5, help="alternating rounds of (a)")
    ap.add_argument(
        "--realtime-seconds",
        type=float,
        default=20.0,
        help="length of each realtime run of (b) and (c); 0 skips them",
    )
    ap.add_argument(
        "--rt-priority",
        type=int,
        default=20,
        metavar="N",
        help="the SCHED_FIFO priority of (c) (default 20)",
    )
    ap.add_argument(
        "--threads", action="store_true", help="print the busiest threads of each service and run"
    )
    ap.add_argument(
        "--only", choices=("a", "b", "c"), action="append", help="run only these parts (repeatable)"
    )
    ap.add_argument(
        "--profile",
        type=int,
        metavar="STEPS",
        help="only profile: one lockstep run of STEPS with both services' loop "
        "callbacks under cProfile; print their top lines",
    )
    args = ap.parse_args()
    if args.profile:
        return _profile(args.profile)
    parts = set(args.only or ("a", "b", "c"))
    work = Path(tempfile.mkdtemp(prefix="dp-hil-bench-"))
    print(f"state payload {STATE_BYTES} B, wrench payload {WRENCH_BYTES} B; {os.cpu_count()} cores")
    rows: list[dict[str, Any]] = []
    if "a" in parts:
        ratios, cpu_ratios, rates, raw_rates, cpus, raw_cpus = [], [], [], [], [], []
        for r in range(1, args.rounds + 1):
            a = ping_pong(args.steps)
            b = hil_loop(args.steps, 1000.0, "lockstep", work)
            cpu_b = b["cpu_s"] / b["steps"] * 1e6 if b["cpu_s"] is not None else float("nan")
            rates.append(b["rate_hz"])
            raw_rates.append(a["rate_hz"])
            cpus.append(cpu_b)
            raw_cpus.append(a["cpu_us_per_step"])
            ratios.append(b["rate_hz"] / a["rate_hz"])
            cpu_ratios.append(cpu_b / a["cpu_us_per_step"])
            print(f"round {r}: raw ping-pong {a['rate_hz']:6.0f} round trips/s, "
                  f"{a['cpu_us_per_step']:5.0f} us CPU each (RTT p50 {a['rtt_us_p50']:.0f} us); "
                  f"lockstep loop {b['rate_hz']:6.0f} steps/s, {cpu_b:5.0f} us CPU each "
                  f"(state->wrench p50 {b['latency_us_p50']:.0f} us); rate ratio "
                  f"{ratios[-1]:.3f}, CPU ratio {cpu_ratios[-1]:.3f}", flush=True)  # fmt: skip
            if args.threads:
                _print_threads("lockstep", b)
        rr, cr = statistics.median(ratios), statistics.median(cpu_ratios)
        print(
            f"(a) lockstep / raw ping-pong, median of {args.rounds}: rate {rr:.3f} "
            f"(target >= 0.9), CPU per step {cr:.3f} (target <= 1.25)"
        )
        med = statistics.median
        rows.append(
            row(
                f"lockstep 1 kHz loop rate (ratio: median of {args.rounds} rounds)",
                f"raw Zenoh ping-pong {med(raw_rates):.0f}/s",
                f"{med(rates):.0f} steps/s",
                rr,
                ">= 0.9",
                rr >= 0.9,
            )
        )
        rows.append(
            row(
                "lockstep CPU per step, both services",
                f"raw ping-pong {med(raw_cpus):.0f} us per RTT",
                f"{med(cpus):.0f} us",
                cr,
                "<= 1.25",
                cr <= 1.25,
            )
        )
    secs = args.realtime_seconds
    if secs > 0 and "b" in parts:
        for rate in (500.0, 1000.0):
            raw = raw_paced(rate, secs, None)
            ours = hil_loop(int(secs * rate), rate, "realtime", work)
            print(_rt_line(f"(b) raw paced loop {rate:g} Hz", raw))
            print(_rt_line(f"(b) realtime loop  {rate:g} Hz", ours), flush=True)
            if args.threads:
                _print_threads(f"realtime {rate:g} Hz", ours)
            d = _late(ours) - _late(raw)
            rows.append(
                row(
                    f"realtime {rate:g} Hz late periods",
                    f"raw paced {_late(raw):.3f} %",
                    f"{_late(ours):.3f} %",
                    f"{d:+.3f} pp",
                    "<= raw + 0.1 pp",
                    d <= 0.1,
                )
            )
    if secs > 0 and "c" in parts:
        rt = ["--rt-priority", str(args.rt_priority)]
        got: dict[str, dict[str, Any]] = {}
        for label, prio in (("normal", None), (f"FIFO {args.rt_priority}", args.rt_priority)):
            with procstat.BusyLoad(2, 2 * secs + 60):
                got[f"raw {label}"] = raw_paced(1000.0, secs, prio)
                got[label] = hil_loop(int(secs * 1000), 1000.0, "realtime", work,
                                      service_args=rt if prio else ())  # fmt: skip
            print(
                _rt_line(
                    f"(c) 2 busy processes, raw paced loop 1 kHz, {label}", got[f"raw {label}"]
                )
            )
            print(_rt_line(f"(c) 2 busy processes, realtime loop  1 kHz, {label}", got[label]),
                  flush=True)  # fmt: skip
            if args.threads:
                _print_threads(f"loaded {label}", got[label])
        ours, raw = got[f"FIFO {args.rt_priority}"], got[f"raw FIFO {args.rt_priority}"]
        rows.append(
            row(
                "1 kHz, 2 busy processes, --rt-priority: late periods",
                f"raw paced (FIFO) {_late(raw):.3f} %",
                f"{_late(ours):.3f} %",
                f"{_late(ours) - _late(raw):+.3f} pp",
                "< 0.1 %",
                _late(ours) < 0.1,
            )
        )
        rows.append(row("1 kHz, 2 busy processes, --rt-priority: latency p99",
                        f"raw paced (FIFO) {raw['latency_us_p99']:.0f} us",
                        f"{ours['latency_us_p99']:.0f} us",
                        ours["latency_us_p99"] / max(raw["latency_us_p99"], 1.0), "< 1000 us",
                        ours["latency_us_p99"] < 1000))  # fmt: skip
    print(json.dumps({"rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
