"""The anchors of the loop benches: raw Zenoh between two Python processes, nothing of dp-hil's.

Both sides open their sessions with the services' settings (peer, loopback TCP, multicast off)
and put with the services' options (express, reliable, congestion control BLOCK), a payload of
the state's size out and one of the wrench's size back. They are what the machine and Zenoh
impose on a loop before any of the project's code runs.

- ``ping_pong``: lockstep, the next ping once the pong is back (round trips/s, RTT, CPU).
- ``paced``: the realtime anchor: a publisher on the monotonic clock (the plant's own
  ``MonotonicClock.sleep_until``) puts one state-sized payload per period, an echo answers each
  with a wrench-sized one; a period is late when the answer to its payload is not in when the
  next period starts, and a schedule more than ``MAX_BEHIND`` periods behind moves on, as in
  plant-service.

Run as a script it is one side of them (the benches start it): ``--pong PORT``, ``--echo PORT``.
"""

from __future__ import annotations

import json
import queue
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
if str(HERE.parent) not in sys.path:
    sys.path.insert(0, str(HERE.parent))

from bench.procstat import cpu_s  # noqa: E402
from interfaces.messages import VehicleState, Wrench  # noqa: E402
from runtime.session import SessionSettings, free_tcp_port, zenoh_config  # noqa: E402

MAX_BEHIND = 5
"""As plant-service's realtime loop: more periods behind than this (the process was starved) and
the schedule moves on instead of a burst of periods that could not be answered."""
STATE_BYTES = len(VehicleState(stamp_ns=0, eta=[0, 0, 0, 1, 0, 0, 0], nu=[0] * 6).to_bytes())
WRENCH_BYTES = len(Wrench(stamp_ns=0, tau=[0] * 6).to_bytes())


def _put_options() -> dict[str, Any]:
    import zenoh

    return {"congestion_control": zenoh.CongestionControl.BLOCK,
            "reliability": zenoh.Reliability.RELIABLE, "express": True}  # fmt: skip


def _realtime(priority: int | None) -> None:
    if priority is not None:
        from runtime import realtime

        realtime.apply(realtime.RealtimeSettings(priority=priority))


def _answer(port: int, priority: int | None) -> None:
    """The far side of both anchors: answer each payload on bench/ping with a wrench-sized one
    on bench/pong that starts with its first 8 bytes (the stamp); a 1-byte payload ends it."""
    import zenoh

    conf = zenoh_config(SessionSettings(listen=(f"tcp/127.0.0.1:{port}",)))
    with zenoh.open(conf) as s:
        pub = s.declare_publisher("bench/pong", **_put_options())
        tail = bytes(WRENCH_BYTES - 8)
        done = threading.Event()

        def on_ping(sample: zenoh.Sample) -> None:
            data = sample.payload.to_bytes()
            if len(data) == 1:
                done.set()
                return
            pub.put(data[:8] + tail)

        _sub = s.declare_subscriber("bench/ping", on_ping)
        _realtime(priority)
        _tok = s.liveliness().declare_token("bench/alive/pong")
        done.wait(3600)


class _Far:
    """The answering process and a session connected to it."""

    def __init__(self, priority: int | None = None) -> None:
        import zenoh

        port = free_tcp_port()
        args = [] if priority is None else ["--rt-priority", str(priority)]
        self.proc = subprocess.Popen([sys.executable, __file__, "--answer", str(port), *args])
        conf = zenoh_config(SessionSettings(connect=(f"tcp/127.0.0.1:{port}",), listen=()))
        self.session = zenoh.open(conf)
        self.pub = self.session.declare_publisher("bench/ping", **_put_options())
        alive: queue.SimpleQueue[int] = queue.SimpleQueue()
        self._lv = self.session.liveliness().declare_subscriber(
            "bench/alive/pong", lambda smp: alive.put(1), history=True
        )
        alive.get(timeout=60)

    def close(self) -> None:
        self.pub.put(b"x")
        self.session.close()
        self.proc.wait(30)


def ping_pong(n: int) -> dict[str, float]:
    """``n`` round trips, the main thread waiting on a queue the pong callback fills (the usual
    Python pattern). Returns round trips/s, RTT p50/p99 (us) and the CPU time of both processes
    per round trip (us, /proc, over the timed part only)."""
    import os

    far = _Far()
    try:
        q: queue.SimpleQueue[int] = queue.SimpleQueue()
        _sub = far.session.declare_subscriber("bench/pong", lambda smp: q.put(1))
        payload = bytes(STATE_BYTES)
        for _ in range(500):  # warm-up
            far.pub.put(payload)
            q.get(timeout=10)
        rtt: list[int] = []
        me, other = os.getpid(), far.proc.pid
        c0 = cpu_s(me) + cpu_s(other)
        t0 = time.perf_counter()
        for _ in range(n):
            a = time.perf_counter_ns()
            far.pub.put(payload)
            q.get(timeout=10)
            rtt.append(time.perf_counter_ns() - a)
        wall = time.perf_counter() - t0
        cpu = cpu_s(me) + cpu_s(other) - c0
        _sub.undeclare()
    finally:
        far.close()
    rtt.sort()
    return {
        "rate_hz": n / wall,
        "rtt_us_p50": rtt[len(rtt) // 2] / 1e3,
        "rtt_us_p99": rtt[int(len(rtt) * 0.99)] / 1e3,
        "cpu_us_per_step": cpu / n * 1e6,
    }


def paced(rate_hz: float, seconds: float, priority: int | None = None) -> dict[str, float]:
    """The raw paced loop at ``rate_hz`` for ``seconds`` (both sides in SCHED_FIFO at
    ``priority`` if given): periods, late ones, answer latency p50/p99 (us)."""
    from runtime.clock import MonotonicClock
    from runtime.histogram import LatencyHistogram

    far = _Far(priority)
    try:
        clock = MonotonicClock()
        lock = threading.Lock()
        sent: dict[int, int] = {}
        newest = [-1]
        hist = LatencyHistogram()

        def on_pong(sample: Any) -> None:
            rx = time.monotonic_ns()
            (stamp,) = struct.unpack_from("<q", sample.payload.to_bytes())
            with lock:
                pub = sent.pop(stamp, None)
                if pub is not None:
                    hist.add(rx - pub)
                    newest[0] = max(newest[0], stamp)

        _sub = far.session.declare_subscriber("bench/pong", on_pong)
        _realtime(priority)
        period = round(1e9 / rate_hz)
        steps = round(seconds * rate_hz)
        tail = bytes(STATE_BYTES - 8)
        stop = threading.Event()
        late = 0
        start = clock.now_ns()
        for k in range(steps):
            stamp = clock.now_ns()
            with lock:
                sent[stamp] = stamp
                if len(sent) > 64:
                    for s in sorted(sent)[:-64]:
                        del sent[s]
            far.pub.put(struct.pack("<q", stamp) + tail)
            clock.sleep_until(start + (k + 1) * period, stop)
            behind = (clock.now_ns() - start) // period - (k + 1)
            if behind > MAX_BEHIND:
                start += behind * period
            with lock:
                if newest[0] < stamp:
                    late += 1
        _sub.undeclare()
    finally:
        far.close()
    return {
        "steps": steps,
        "late_periods": late,
        "latency_us_p50": hist.percentile_us(50) or 0.0,
        "latency_us_p99": hist.percentile_us(99) or 0.0,
    }


def main() -> int:
    if sys.argv[1:2] == ["--answer"]:
        prio = int(sys.argv[4]) if sys.argv[3:4] == ["--rt-priority"] else None
        _answer(int(sys.argv[2]), prio)
        return 0
    if sys.argv[1:2] == ["--paced"]:  # quick look: --paced RATE SECONDS [PRIORITY]
        prio = int(sys.argv[4]) if len(sys.argv) > 4 else None
        print(json.dumps(paced(float(sys.argv[2]), float(sys.argv[3]), prio)))
        return 0
    print(json.dumps(ping_pong(int(sys.argv[1]) if len(sys.argv) > 1 else 10_000)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
