"""Zenoh overhead of the HIL loop, measured in one run.

(a) raw Zenoh ping-pong between two Python processes with the services' session settings (peer,
    loopback TCP, multicast off, express, reliable, congestion control BLOCK): a payload of the
    state's size out, one of the wrench's size back;
(b) the lockstep HIL loop: plant-service and dp-service as separate processes (plant step +
    controller step + both codecs + status), at 1 kHz state rate with a 1 ms RK4 step (one
    plant step per message, so (b) and (a) do the same number of round trips), and the default
    100 Hz with 10 RK4 steps per period for reference;
(c) realtime at 500 Hz for --realtime-seconds (default 60): late periods, state-to-wrench latency.

Prints both rates and the ratio (b)/(a), in alternating rounds (median reported); target >= 0.8.
Usage: ``.venv/bin/python bench/bench_hil_loop.py [--steps N] [--rounds R] [--realtime-seconds S]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Sequence
from pathlib import Path

from interfaces.messages import VehicleState, Wrench
from interfaces.scenario import load_scenario
from interfaces.session import SessionSettings, free_tcp_port, zenoh_config

STATE_BYTES = len(VehicleState(stamp_ns=0, eta=[0, 0, 0, 1, 0, 0, 0], nu=[0] * 6).to_bytes())
WRENCH_BYTES = len(Wrench(stamp_ns=0, tau=[0] * 6).to_bytes())


def _pong(port: int) -> None:
    import threading

    import zenoh

    conf = zenoh_config(SessionSettings(listen=(f"tcp/127.0.0.1:{port}",)))
    with zenoh.open(conf) as s:
        kw = {"congestion_control": zenoh.CongestionControl.BLOCK,
              "reliability": zenoh.Reliability.RELIABLE, "express": True}  # fmt: skip
        pub = s.declare_publisher("bench/pong", **kw)
        reply = bytes(WRENCH_BYTES)
        done = threading.Event()

        def on_ping(sample: zenoh.Sample) -> None:
            if len(sample.payload) == 1:  # the end: no reply (the session is about to close)
                done.set()
                return
            pub.put(reply)

        _sub = s.declare_subscriber("bench/ping", on_ping)
        _tok = s.liveliness().declare_token("bench/alive/pong")
        done.wait(600)


def ping_pong(n: int, chained: bool = False) -> tuple[float, float, float]:
    """Round trips per second, p50 and p99 round trip in us.

    Plain: the main thread puts a ping and waits on a queue the pong callback fills (the usual
    Python pattern; ~0.2 ms RTT as design.md measured). Chained: the next ping is put from inside
    the pong callback, with no thread hand-off: Zenoh's floor in Python, and the pattern
    plant-service's lockstep loop uses. p50/p99 are per round trip in both.
    """
    import queue

    import zenoh

    port = free_tcp_port()
    child = subprocess.Popen([sys.executable, __file__, "--pong", str(port)])
    try:
        conf = zenoh_config(SessionSettings(connect=(f"tcp/127.0.0.1:{port}",), listen=()))
        with zenoh.open(conf) as s:
            kw = {"congestion_control": zenoh.CongestionControl.BLOCK,
                  "reliability": zenoh.Reliability.RELIABLE, "express": True}  # fmt: skip
            pub = s.declare_publisher("bench/ping", **kw)
            q: queue.SimpleQueue[int] = queue.SimpleQueue()
            _sub = s.declare_subscriber("bench/pong", lambda smp: q.put(1))
            alive = queue.SimpleQueue()
            _lv = s.liveliness().declare_subscriber("bench/alive/pong", lambda smp: alive.put(1),
                                                    history=True)  # fmt: skip
            alive.get(timeout=30)
            payload = bytes(STATE_BYTES)
            for _ in range(500):  # warm-up
                pub.put(payload)
                q.get(timeout=10)
            rtt: list[int] = []
            if chained:
                import threading

                done = threading.Event()
                last = [0]
                _sub.undeclare()

                def on_pong(smp: zenoh.Sample) -> None:
                    now = time.perf_counter_ns()
                    rtt.append(now - last[0])
                    if len(rtt) >= n:
                        done.set()
                        return
                    last[0] = time.perf_counter_ns()
                    pub.put(payload)

                _sub2 = s.declare_subscriber("bench/pong", on_pong)
                t0 = time.perf_counter()
                last[0] = time.perf_counter_ns()
                pub.put(payload)
                done.wait(600)
                wall = time.perf_counter() - t0
            else:
                t0 = time.perf_counter()
                for _ in range(n):
                    a = time.perf_counter_ns()
                    pub.put(payload)
                    q.get(timeout=10)
                    rtt.append(time.perf_counter_ns() - a)
                wall = time.perf_counter() - t0
            pub.put(b"x")
    finally:
        child.wait(30)
    rtt.sort()
    return n / wall, rtt[len(rtt) // 2] / 1e3, rtt[int(len(rtt) * 0.99)] / 1e3


def hil_loop(steps: int, rate_hz: float, mode: str, workdir: Path,
             beside: list[str] | None = None, service_args: Sequence[str] = ()
             ) -> dict[str, float]:  # fmt: skip
    """Run plant-service + dp-service directly (no launcher) and return the plant's summary.

    ``beside``: a command started with the services, given ``--connect ENDPOINT --namespace NS``
    of the run, and killed when the run ends (bench_flood's flooder). ``service_args``: more
    flags for both services (e.g. ``--rt-priority``)."""
    import dataclasses

    sc = load_scenario("pitch90")
    duration = steps / rate_hz
    sc = dataclasses.replace(sc, duration=duration, rate_hz=rate_hz, path="")
    from interfaces.scenario import Mode

    sc = dataclasses.replace(sc, mode=Mode(mode))
    scen = workdir / f"bench-{mode}-{rate_hz:g}.toml"
    scen.write_text(sc.to_toml())
    port = free_tcp_port()
    ns = f"bench/t{uuid.uuid4().hex[:8]}"
    summary = workdir / f"summary-{mode}-{rate_hz:g}.json"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    common = ["--scenario", str(scen), "--namespace", ns, *service_args]
    logs = [open(workdir / f"{m}.log", "w") for m in ("dp", "plant")]  # noqa: SIM115
    ctrl = subprocess.Popen([sys.executable, "-m", "dp_service", *common, "--listen",
                             f"tcp/127.0.0.1:{port}"],
                            stdout=logs[0], stderr=logs[0], env=env)  # fmt: skip
    plant = subprocess.Popen([sys.executable, "-m", "plant_service", *common, "--connect",
                              f"tcp/127.0.0.1:{port}", "--summary", str(summary)],
                             stdout=logs[1], stderr=logs[1], env=env)  # fmt: skip
    side = None
    if beside is not None:
        side = subprocess.Popen([*beside, "--connect", f"tcp/127.0.0.1:{port}", "--namespace", ns],
                                env=env)  # fmt: skip
    try:
        code = plant.wait(duration * 5 + 120)
    finally:
        if side is not None:
            side.kill()
            side.wait(30)
        ctrl.send_signal(2)
        ctrl.wait(30)
        for f in logs:
            f.close()
    if code != 0:
        msg = f"plant-service exited {code}; see {workdir}"
        raise RuntimeError(msg)
    return json.loads(summary.read_text())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=20_000,
                    help="round trips in (a) and states in (b)")
    ap.add_argument("--rounds", type=int, default=5,
                    help="alternating (a), (b) rounds; the ratio is their median")
    ap.add_argument("--realtime-seconds", type=float, default=60.0,
                    help="length of (c); 0 skips it")
    ap.add_argument("--pong", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.pong:
        _pong(args.pong)
        return 0
    work = Path(tempfile.mkdtemp(prefix="dp-hil-bench-"))
    print(f"state payload {STATE_BYTES} B, wrench payload {WRENCH_BYTES} B; {os.cpu_count()} cores")
    # (a) and (b) alternate, round by round: on a shared 2-core machine both drift with the
    # load, and a ratio of two runs taken minutes apart would mostly measure the drift.
    ratios, rates_a, rates_b = [], [], []
    for r in range(1, args.rounds + 1):
        rate_a, p50, p99 = ping_pong(args.steps)
        print(f"round {r}: (a) raw Zenoh ping-pong, main thread waits: {rate_a:8.0f} "
              f"round trips/s  (RTT p50 {p50:.0f} us, p99 {p99:.0f} us)")  # fmt: skip
        b = hil_loop(args.steps, 1000.0, "lockstep", work)
        print(f"round {r}: (b) lockstep HIL loop, 1 kHz, 1 RK4 step per state: "
              f"{b['rate_hz']:8.0f} steps/s  (state->wrench p50 {b['latency_us_p50']:.0f} us, "
              f"p99 {b['latency_us_p99']:.0f} us); "
              f"(b)/(a) = {b['rate_hz'] / rate_a:.3f}")  # fmt: skip
        ratios.append(b["rate_hz"] / rate_a)
        rates_a.append(rate_a)
        rates_b.append(b["rate_hz"])
    print(f"(a) median {statistics.median(rates_a):.0f} round trips/s, (b) median "
          f"{statistics.median(rates_b):.0f} steps/s over {args.rounds} rounds")
    print(f"    ratio (b)/(a): median {statistics.median(ratios):.3f}, per round "
          f"{', '.join(f'{x:.3f}' for x in ratios)} (target >= 0.8)")
    rate_a2, p50, p99 = ping_pong(args.steps, chained=True)
    print(f"(a') raw Zenoh ping-pong, chained callbacks: {rate_a2:8.0f} round trips/s  "
          f"(RTT p50 {p50:.0f} us, p99 {p99:.0f} us)")
    b2 = hil_loop(min(args.steps, 5000), 100.0, "lockstep", work)
    print(f"    for reference, the default 100 Hz with 10 RK4 steps per state: "
          f"{b2['rate_hz']:.0f} steps/s")
    if args.realtime_seconds > 0:
        steps = int(args.realtime_seconds * 500)
        c = hil_loop(steps, 500.0, "realtime", work)
        late = c["late_periods"] / c["steps"]
        print(f"(c) realtime 500 Hz for {args.realtime_seconds:g} s: {c['steps']} periods, late "
              f"{c['late_periods']} ({late * 100:.3f} %; target < 0.5 %), state->wrench latency "
              f"p50 {c['latency_us_p50']:.0f} us, p99 {c['latency_us_p99']:.0f} us "
              f"(target p99 < 1000 us), "
              f"zero-thrust periods {c['zero_thrust_periods']}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
