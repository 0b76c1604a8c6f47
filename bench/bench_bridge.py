"""Wrench-in to MAVLink-out latency through mavlink-bridge (a separate process), p50/p99.

The benchmark process plays both ends: a Zenoh peer that publishes WrenchStamped on {ns}/wrench
(and holds the controller's liveliness token), and a MAVLink "vehicle" on a UDP port (heartbeats
in MANUAL, COMMAND_ACKs) that receives what the bridge sends. The bridge runs as its own process
(``python -m bridge``). Each wrench has a distinct tau; the command it must produce is computed in
this process with the same mapper, so every received command is matched to its wrench exactly.
Latency = receipt of the command's last datagram (the RC override) - the instant before the
Zenoh put, both on this process's monotonic clock. Wrenches go out at 50 Hz (the loop's rate);
only the first appearance of each command counts (the bridge re-sends the last one at 50 Hz).

The "vehicle" answers the bridge's preflight as an ArduSub 4.6 BlueROV2 Heavy would
(AUTOPILOT_VERSION, the parameters of ``ardusub_sim.firmware.default_params``, joystick gain 1):
pitch and roll travel in MANUAL_CONTROL s, t, one datagram per command. Thrusters mode is not
measured: the bridge refuses it on ArduSub.

The anchor, in the same run: a raw relay (``--relay``, its own process like the bridge), a
Zenoh subscriber that sends one MANUAL_CONTROL per wrench with no mapping (x, y carry the
wrench's stamp). Target: bridge p99 <= 1.5 x relay p99, and the mapping alone p50 < 100 us.

Also printed: the bridge's own figures (wrench receipt -> last send returned, and its
``mapper.command``, from its --summary) and the mapping alone in this process, wrench after
wrench (``mapper.command``, caches warm: the figure the target is for). The last line is JSON
for ``make bench``: ``{"rows": [{"figure", "anchor", "value", "ratio", "target", "pass"},
...]}`` (the mapping's p50 against 100 us and the large wrenches' p99 against one 50 Hz period,
both anchored "absolute"; the bridge's end-to-end p99 over the relay's against 1.5).

Run: .venv/bin/python bench/bench_bridge.py [--count N] [--rate HZ] [--profile DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import select
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout, no install

from ardusub_sim import firmware as fw  # noqa: E402
from bridge.config import load_bridge_config  # noqa: E402
from bridge.link import mavutil_v2  # noqa: E402
from bridge.mappers import ManualControlOut, RcOverrideOut, make_mapper  # noqa: E402
from bridge.vehicle_setup import assess  # noqa: E402
from interfaces.keys import Keys, Role  # noqa: E402
from interfaces.messages import Wrench  # noqa: E402
from runtime.clock import MonotonicClock  # noqa: E402
from runtime.session import SessionSettings, free_tcp_port, zenoh_config  # noqa: E402

PROFILER = ROOT / "bench" / "profile_service.py"
SIGMA = np.array([15.0, 15.0, 15.0, 0.8, 0.8, 0.8])
"""Typical DP wrench spread, N and N m (B+ tau stays within the limits for nearly all)."""


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def pct(values: Sequence[float], p: float) -> float:
    return float(np.percentile(np.asarray(values), p))


GENERATION = fw.Generation.V4_6
PARAMS = fw.default_params(GENERATION) | {"JS_GAIN_DEFAULT": 1.0}


class Vehicle:
    """The MAVLink end: answers the bridge's heartbeats, commands and parameter reads, and
    timestamps what arrives."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil_v2().mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1,
                                                    source_component=1)  # fmt: skip
        self.mav = self.conn.mav
        self.received: list[tuple[int, Any]] = []  # (receive ns, message)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _send(self, fn: Any) -> None:
        with self._lock:
            fn()

    def _loop(self) -> None:
        next_hb = next_pos = 0
        while not self._stop.is_set():
            now = time.monotonic_ns()
            if now >= next_hb:
                self._send(lambda: self.mav.heartbeat_send(12, 3, 1, 19, 4))  # MANUAL, disarmed
                next_hb = now + 1_000_000_000
            if now >= next_pos:  # a position fix, or the bridge holds its outputs neutral
                self._send(lambda: self.mav.local_position_ned_send(0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                                                    0.0))  # fmt: skip
                next_pos = now + 200_000_000
            ready, _, _ = select.select([self.conn.fd], [], [], 0.05)
            if not ready:
                continue
            t = time.monotonic_ns()
            m = self.conn.recv_msg()
            while m is not None:
                kind = m.get_type()
                if kind in ("MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE"):
                    self.received.append((t, m))
                elif kind == "COMMAND_LONG":
                    self._send(
                        lambda m=m: self.mav.command_ack_send(
                            m.command, 0, 0, 0, m.get_srcSystem(), m.get_srcComponent()
                        )
                    )
                    if m.command == 512:  # REQUEST_MESSAGE: AUTOPILOT_VERSION
                        self._send(
                            lambda: self.mav.autopilot_version_send(
                                0,
                                fw.flight_sw_version(GENERATION),
                                0,
                                0,
                                0,
                                b"\0" * 8,
                                b"\0" * 8,
                                b"\0" * 8,
                                0,
                                0,
                                0,
                            )
                        )
                elif kind == "PARAM_REQUEST_READ":
                    name = m.param_id.rstrip("\x00")
                    if name in PARAMS:
                        self._send(
                            lambda name=name: self.mav.param_value_send(
                                name.encode(), PARAMS[name], 9, len(PARAMS), 0
                            )
                        )
                m = self.conn.recv_msg()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.conn.close()


def key_of(messages: Sequence[Any]) -> tuple[int, ...]:
    """The values that identify one command on the wire (ours or pymavlink's messages)."""
    out: list[int] = []
    for m in messages:
        if isinstance(m, ManualControlOut):
            out += [m.x, m.y, m.z, m.r, m.s, m.t]
        elif isinstance(m, RcOverrideOut):
            out += list(m.channels)
        elif m.get_type() == "MANUAL_CONTROL":
            out += [m.x, m.y, m.z, m.r, m.s, m.t]
        else:
            out += [getattr(m, f"chan{i}_raw") for i in range(1, 19)]
    return tuple(out)


def run_case(name: str, mode_args: list[str], taus: np.ndarray, rate: float,
             profile: Path | None = None) -> dict[str, Any]:  # fmt: skip
    """One case through the bridge process; with ``profile``, its ``_on_wrench`` runs under
    cProfile (bench/profile_service.py) and the stats go to that file."""
    import zenoh

    port = free_tcp_port()
    udp = free_udp_port()
    keys = Keys(f"bench/t{uuid.uuid4().hex[:8]}")
    ep = f"tcp/127.0.0.1:{port}"
    folder = Path(tempfile.mkdtemp())
    summary = folder / "bridge.json"
    log_path = folder / "bridge.log"
    log = log_path.open("w")
    cfg = load_bridge_config(overrides={"output.mode": (mode_args[1], "--output-mode")}
                             if mode_args else None)  # fmt: skip
    pre = assess(fw.flight_sw_version(GENERATION), PARAMS, cfg)
    assert pre.ok, pre.report()
    mapper = make_mapper(cfg.vehicle, cfg.output, pre.setup)
    t0 = time.perf_counter()
    cmds = [mapper.command(t) for t in taus]
    compute_us = (time.perf_counter() - t0) / len(taus) * 1e6
    single = []
    for t in taus[:200]:
        a = time.perf_counter_ns()
        mapper.command(t)
        single.append((time.perf_counter_ns() - a) / 1e3)
    expected: dict[tuple[int, ...], int] = {}
    ambiguous = set()
    for k, c in enumerate(cmds):
        key = key_of(c.messages)
        if key in expected:
            ambiguous.add(key)
        expected[key] = k
    n_msgs = len(cmds[0].messages)
    vehicle = Vehicle(udp)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with zenoh.open(zenoh_config(SessionSettings(listen=(ep,)))) as session:
        ready = threading.Event()
        sub = session.liveliness().declare_subscriber(
            keys.alive(Role.BRIDGE), lambda s: ready.set(), history=True
        )
        token = session.liveliness().declare_token(keys.alive(Role.CONTROLLER))
        launch = ([sys.executable, "-m", "bridge"] if profile is None
                  else [sys.executable, str(PROFILER), str(profile), "bridge"])  # fmt: skip
        proc = subprocess.Popen(
            [*launch, "--connection", f"udpout:127.0.0.1:{udp}",
             "--namespace", keys.namespace, "--connect", ep, "--summary", str(summary),
             *mode_args],
            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=log, text=True,
        )  # fmt: skip
        try:
            if not ready.wait(60):
                msg = f"{name}: the bridge did not come up: {log_path.read_text()}"
                raise RuntimeError(msg)
            pub = session.declare_publisher(
                keys.wrench, express=True, congestion_control=zenoh.CongestionControl.BLOCK
            )
            clock = MonotonicClock()
            stop = threading.Event()
            payloads = [Wrench(stamp_ns=k + 1, tau=t).to_bytes() for k, t in enumerate(taus)]
            sent_ns = [0] * len(taus)
            period = int(1e9 / rate)
            start = clock.now_ns() + period
            for k, data in enumerate(payloads):
                clock.sleep_until(start + k * period, stop)
                sent_ns[k] = time.monotonic_ns()
                pub.put(data)
            clock.sleep_until(clock.now_ns() + 200_000_000, stop)
        finally:
            proc.send_signal(2)
            proc.wait(30)
            token.undeclare()
            sub.undeclare()
            vehicle.close()
            log.close()
    # pair MANUAL_CONTROL with the override after it (pilot), or take each override (thrusters)
    lat = []
    rx = vehicle.received
    seen: set[int] = set()
    i = 0
    while i + n_msgs <= len(rx):
        group = [m for _, m in rx[i : i + n_msgs]]
        key = key_of(group)
        if key in expected and key not in ambiguous:
            k = expected[key]
            if sent_ns[k] and k not in seen:  # the first time only: later ones are re-sends
                seen.add(k)
                lat.append((rx[i + n_msgs - 1][0] - sent_ns[k]) / 1e3)
            i += n_msgs
        else:
            i += 1
    fig = json.loads(summary.read_text()) if summary.exists() else {}
    saturated = float(np.mean([any(c.saturated) for c in cmds]))
    return {"name": name, "matched": len(lat), "sent": len(taus), "lat": lat,
            "bridge_p50": fig.get("wrench_to_send_us_p50"),
            "bridge_p99": fig.get("wrench_to_send_us_p99"),
            "bridge_map_p50": fig.get("mapping_us_p50"),
            "bridge_map_p99": fig.get("mapping_us_p99"),
            "compute_mean": compute_us, "compute_p50": statistics.median(single),
            "compute_p99": pct(single, 99), "saturated": saturated}  # fmt: skip


def relay(endpoint: str, namespace: str, udp: int) -> int:
    """The anchor: every wrench -> one MANUAL_CONTROL, x, y = its stamp (mod 1000, // 1000)."""
    import zenoh

    keys = Keys(namespace)
    conn = mavutil_v2().mavlink_connection(f"udpout:127.0.0.1:{udp}", source_system=255,
                                           source_component=190)  # fmt: skip
    lock = threading.Lock()

    def on_wrench(sample: Any) -> None:
        k = Wrench.from_bytes(bytes(sample.payload)).stamp_ns
        with lock:
            conn.mav.manual_control_send(1, k % 1000, k // 1000 % 1000, 500, 0, 0)

    with zenoh.open(zenoh_config(SessionSettings(connect=(endpoint,)))) as session:
        sub = session.declare_subscriber(keys.wrench, on_wrench)
        token = session.liveliness().declare_token(keys.alive(Role.BRIDGE))
        sys.stdin.read()  # until the benchmark closes our stdin
        token.undeclare()
        sub.undeclare()
    return 0


def run_relay(taus: np.ndarray, rate: float) -> list[float]:
    """End-to-end latencies (us) through the raw relay process."""
    import zenoh

    port, udp = free_tcp_port(), free_udp_port()
    keys = Keys(f"bench/t{uuid.uuid4().hex[:8]}")
    ep = f"tcp/127.0.0.1:{port}"
    vehicle = Vehicle(udp)
    with zenoh.open(zenoh_config(SessionSettings(listen=(ep,)))) as session:
        ready = threading.Event()
        sub = session.liveliness().declare_subscriber(
            keys.alive(Role.BRIDGE), lambda s: ready.set(), history=True
        )
        proc = subprocess.Popen(
            [sys.executable, __file__, "--relay", ep, keys.namespace, str(udp)],
            cwd=ROOT,
            stdin=subprocess.PIPE,
            text=True,
        )
        try:
            if not ready.wait(60):
                msg = "the relay did not come up"
                raise RuntimeError(msg)
            pub = session.declare_publisher(
                keys.wrench, express=True, congestion_control=zenoh.CongestionControl.BLOCK
            )
            clock = MonotonicClock()
            stop = threading.Event()
            sent_ns = [0] * len(taus)
            period = int(1e9 / rate)
            start = clock.now_ns() + period
            for k, t in enumerate(taus):
                data = Wrench(stamp_ns=k + 1, tau=t).to_bytes()
                clock.sleep_until(start + k * period, stop)
                sent_ns[k] = time.monotonic_ns()
                pub.put(data)
            clock.sleep_until(clock.now_ns() + 200_000_000, stop)
        finally:
            assert proc.stdin is not None
            proc.stdin.close()
            proc.wait(30)
            sub.undeclare()
            vehicle.close()
    lat = []
    for t, m in vehicle.received:
        k = m.x + 1000 * m.y
        if 1 <= k <= len(taus) and sent_ns[k - 1]:
            lat.append((t - sent_ns[k - 1]) / 1e3)
    return lat


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--relay"]:
        return relay(argv[1], argv[2], int(argv[3]))
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--count", type=int, default=1000, help="wrenches per case (default 1000)")
    parser.add_argument("--rate", type=float, default=50.0, help="wrench rate, Hz (default 50)")
    parser.add_argument(
        "--profile",
        type=Path,
        default=None,
        metavar="DIR",
        help="run the bridge's wrench callback under cProfile; DIR/<case>.prof",
    )
    args = parser.parse_args(argv)
    rng = np.random.default_rng(7)
    typical = rng.normal(size=(args.count, 6)) * SIGMA
    large = rng.normal(size=(args.count, 6)) * SIGMA * 6.0
    cases = [("pilot (ArduSub 4.6: MANUAL_CONTROL with s, t), typical wrenches", [], typical),
             ("pilot, large wrenches (most saturate)", [], large)]  # fmt: skip
    if args.profile is not None:
        args.profile.mkdir(parents=True, exist_ok=True)
    print(
        f"mavlink-bridge latency: {args.count} wrenches per case at {args.rate:g} Hz; "
        f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}"
    )
    print("  end to end = Zenoh put of the wrench -> last MAVLink datagram of its command received")
    anchor = run_relay(typical, args.rate)
    relay_p99 = pct(anchor, 99)
    print(
        f"raw relay (one MANUAL_CONTROL per wrench, no mapping): {len(anchor)}/{args.count} "
        f"received"
    )
    print(f"  end to end       p50 {pct(anchor, 50):7.0f} us  p99 {relay_p99:7.0f} us  "
          f"max {max(anchor):7.0f} us")  # fmt: skip
    results = []
    for case, (name, mode_args, taus) in enumerate(cases):
        prof = None if args.profile is None else args.profile / f"case{case}.prof"
        r = run_case(name, mode_args, taus, args.rate, prof)
        results.append(r)
        lat = r["lat"]
        print(
            f"{r['name']}: {r['matched']}/{r['sent']} matched, "
            f"{100 * r['saturated']:.0f} % saturated"
        )
        if lat:
            print(f"  end to end       p50 {pct(lat, 50):7.0f} us  p99 {pct(lat, 99):7.0f} us  "
                  f"max {max(lat):7.0f} us")  # fmt: skip
        if r["bridge_p50"] is not None:
            print(f"  inside bridge    p50 {r['bridge_p50']:7.0f} us  p99 {r['bridge_p99']:7.0f} us"
                  "  (wrench callback entry -> send returned)")  # fmt: skip
        print(f"  mapping alone    p50 {r['compute_p50']:7.0f} us  p99 {r['compute_p99']:7.0f} us"
              f"  mean {r['compute_mean']:.0f} us (in this process)")  # fmt: skip
        if r["bridge_map_p50"] is not None:
            print(
                f"  mapping in bridge p50 {r['bridge_map_p50']:6.0f} us  p99 "
                f"{r['bridge_map_p99']:7.0f} us  (one wrench per period: caches cold)"
            )
        if lat:
            print(f"  bridge p99 / relay p99 = {pct(lat, 99) / relay_p99:.2f} (target <= 1.5); "
                  f"mapping p50 {r['compute_p50']:.0f} us (target < 100)")  # fmt: skip
    typical, large = results
    rows = [
        _row(
            "mapping alone p50, typical wrenches, us",
            "absolute",
            typical["compute_p50"],
            None,
            100.0,
            typical["compute_p50"] < 100.0,
        ),
        _row(
            "mapping alone p99, large wrenches, us (one 50 Hz period)",
            "absolute",
            large["compute_p99"],
            None,
            20_000.0,
            large["compute_p99"] < 20_000.0,
        ),
    ]
    if typical["lat"]:
        p99 = pct(typical["lat"], 99)
        rows.append(_row("bridge end-to-end p99, typical wrenches, us", "raw relay p99", p99,
                         p99 / relay_p99, 1.5, p99 / relay_p99 <= 1.5))  # fmt: skip
    print(json.dumps({"rows": rows}))
    return 0


def _row(figure: str, anchor: str, value: float, ratio: float | None, target: float,
         ok: bool) -> dict[str, Any]:  # fmt: skip
    return {
        "figure": figure,
        "anchor": anchor,
        "value": round(value, 1),
        "ratio": None if ratio is None else round(ratio, 3),
        "target": target,
        "pass": bool(ok),
    }


if __name__ == "__main__":
    sys.exit(main())
