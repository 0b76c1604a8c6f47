"""More than one machine: topside and vehicle hosts as network namespaces, one Zenoh router.

Three namespaces made per test (see netns_support): "topside" runs dp-service, "vehicle" runs
plant-service (realtime, 100 Hz) and an observer, and a hub between them runs ``hil.router``
listening on its two veth addresses. Services are Zenoh clients of the router: the hosts have no
route to each other, so every sample crosses the router. Measured from the vehicle side (the
observer's session in the vehicle namespace, and the plant's own --summary):

- the 90 deg pitch scenario converges across the hosts; pulling the topside's cable for 2 s gives
  zero thrust (the plant's wrench watchdog) while it is out, and control resumes after;
- delay, jitter and loss on the topside link degrade the loop gracefully (netem when the kernel
  has it, else a TCP proxy that delays, jitters and stalls chunks and drops its connection).

Each test prints its figures. Skipped, with the reason, where namespaces cannot be made.
"""

from __future__ import annotations

import errno
import json
import math
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from netns_support import (
    PREFIX,
    Hosts,
    Impairment,
    Observed,
    Proc,
    Procs,
    Seen,
    netem_unavailable,
    netns_unavailable,
    observer_argv,
    procs,
    proxy_argv,
    remove_stale_namespaces,
)
from support import within

from physics.quaternion import quat_angle
from physics.scenario import load_scenario

pytestmark = pytest.mark.integration

PORT = 7447  # the router's, inside namespaces of our own: no collisions
PROXY_PORT = 17447
RATE_HZ = 100.0
PERIOD_MS = 1e3 / RATE_HZ
WRENCH_TIMEOUT_S = 0.1  # plant-service default
OUTAGE_S = 2.0
ETA_D = load_scenario("pitch90").setpoints[0].eta_d  # the NED origin at 90 deg pitch

# Services reconnect to the router at most ~0.2 s after the link is back (Zenoh's default retry
# starts at 1 s and doubles to 4 s); gossip off: clients talk only to their router anyway.
SERVICE_ZENOH = {
    "connect": {
        "retry": {"period_init_ms": 100, "period_max_ms": 200, "period_increase_factor": 1.5},
    },
    "scouting": {"gossip": {"enabled": False}},
}


@pytest.fixture
def hosts() -> Iterator[Hosts]:
    why = netns_unavailable()
    if why is not None:
        pytest.skip(f"network namespaces unavailable: {why}")
    with Hosts(("topside", "vehicle")) as h:
        yield h


@pytest.fixture
def ps(hosts: Hosts, tmp_path: Path) -> Iterator[Procs]:
    """The test's processes, all stopped before its namespaces go."""
    with procs(tmp_path) as p:
        yield p


def listed_namespaces() -> set[str]:
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=True)
    return {line.split(" ", 1)[0] for line in out.stdout.splitlines()}


def test_hosts_reach_only_the_hub_and_are_deleted_even_after_a_failure(hosts: Hosts) -> None:
    top, veh = hosts["topside"], hosts["vehicle"]
    names = {hosts.hub, top.netns, veh.netns}
    assert names <= listed_namespaces()

    def connect(ns: str, addr: str) -> str:
        code = (f"import socket\ntry:\n socket.create_connection(({addr!r}, 9), timeout=2)\n"
                f"except OSError as e:\n print(e.errno)")  # fmt: skip
        r = subprocess.run(["ip", "netns", "exec", ns, sys.executable, "-c", code],
                           capture_output=True, text=True, timeout=20, check=True)  # fmt: skip
        return r.stdout.strip()

    # the hub answers (nothing listens on port 9: refused); the other host is not routable
    assert connect(top.netns, top.hub_addr) == str(errno.ECONNREFUSED)
    assert connect(top.netns, veh.addr) == str(errno.ENETUNREACH)
    assert connect(veh.netns, top.addr) == str(errno.ENETUNREACH)

    with pytest.raises(RuntimeError, match="the test failed here"), Hosts(("a", "b")) as other:
        made = {other.hub, other["a"].netns, other["b"].netns}
        assert made <= listed_namespaces()
        raise RuntimeError("the test failed here")
    assert not made & listed_namespaces()

    # a leftover of an aborted run (its process is gone) is swept by the next Hosts
    no_pid = int(Path("/proc/sys/kernel/pid_max").read_text())  # pids are below it
    stale = f"{PREFIX}-{no_pid}-{hosts.tag[-6:]}-hub"
    subprocess.run(["ip", "netns", "add", stale], check=True)
    try:
        assert stale in remove_stale_namespaces()
        assert stale not in listed_namespaces()
        assert names <= listed_namespaces()  # a live run's namespaces are left alone
    finally:
        subprocess.run(["ip", "netns", "del", stale], capture_output=True, check=False)


def attitude_error_deg(s: Seen) -> float:
    """Angle between the observed attitude and pitch90's setpoint, deg."""
    return math.degrees(quat_angle(np.array(s.values[3:7]), ETA_D[3:]))


def position_error_m(s: Seen) -> float:
    """Distance from pitch90's goal, m."""
    return float(np.linalg.norm(np.array(s.values[:3]) - ETA_D[:3]))


@dataclass
class Loop:
    """One run across the hosts: its processes, what the observer saw, the plant's summary file,
    and how the topside link was impaired ("direct": not; "netem"; "proxy")."""

    router: Proc
    observer: Proc
    controller: Proc
    plant: Proc
    proxy: Proc | None
    seen: Observed
    summary: Path
    link: str

    def summary_figures(self) -> dict[str, Any]:
        return dict(json.loads(self.summary.read_text()))

    def observer_rejections(self) -> list[str]:
        return [ln for ln in self.observer.output().splitlines() if ln.startswith("rejected")]


def start_loop(hosts: Hosts, ps: Procs, tmp_path: Path, *, steps: int,
               impairment: Impairment | None = None) -> Loop:  # fmt: skip
    """Router, observer, dp-service (through the impaired link if asked) and plant-service."""
    top, veh, ns = hosts["topside"], hosts["vehicle"], f"test/netns_{hosts.tag[-6:]}"
    router = ps.module("router", "hil.router", "--listen", f"tcp/{top.hub_addr}:{PORT}",
                       "--listen", f"tcp/{veh.hub_addr}:{PORT}", netns=hosts.hub)  # fmt: skip
    router.wait_line("router up")
    zconf = tmp_path / "service-zenoh.json5"
    zconf.write_text(json.dumps(SERVICE_ZENOH))
    ctrl_connect, link, proxy = f"tcp/{top.hub_addr}:{PORT}", "direct", None
    if impairment is not None:
        if netem_unavailable(top.netns, top.dev) is None:
            hosts.netem("topside", impairment.netem())
            link = "netem"
        else:
            argv = proxy_argv(f"127.0.0.1:{PROXY_PORT}", f"{top.hub_addr}:{PORT}", impairment,
                              seed=6)  # fmt: skip
            proxy = ps.start("proxy", argv, netns=top.netns)
            proxy.wait_line("proxy ready")
            ctrl_connect, link = f"tcp/127.0.0.1:{PROXY_PORT}", "proxy"
    seen = Observed()
    observer = ps.start("observer", observer_argv(f"tcp/{veh.hub_addr}:{PORT}", ns),
                        netns=veh.netns, on_line=seen)  # fmt: skip
    observer.wait_line("observer ready")
    client = ["-n", ns, "--zenoh-mode", "client", "--zenoh-config", str(zconf)]
    ctrl = ps.module("controller", "dp_service", "--scenario", "pitch90", *client,
                     "--connect", ctrl_connect, netns=top.netns)  # fmt: skip
    summary = tmp_path / "plant-summary.json"
    plant = ps.module("plant", "plant_service", "--scenario", "pitch90", "--mode", "realtime",
                      "--rate", str(RATE_HZ), "--steps", str(steps), "--summary", str(summary),
                      *client, "--connect", f"tcp/{veh.hub_addr}:{PORT}",
                      netns=veh.netns)  # fmt: skip
    return Loop(router=router, observer=observer, controller=ctrl, plant=plant, proxy=proxy,
                seen=seen, summary=summary, link=link)  # fmt: skip


def test_pitch90_across_hosts_survives_a_2s_cable_pull(hosts: Hosts, ps: Procs,
                                                      tmp_path: Path) -> None:  # fmt: skip
    run = start_loop(hosts, ps, tmp_path, steps=100_000)  # stopped by SIGINT below
    seen = run.seen
    t_start = time.monotonic_ns()

    def settled(s: Seen) -> bool:
        return attitude_error_deg(s) < 0.5 and position_error_m(s) < 0.02

    first = seen.wait_for("S", settled, timeout=40)
    settle_s = (first.rx_ns - t_start) / 1e9

    t_pull = time.monotonic_ns()
    hosts.set_link("topside", up=False)
    t_down = time.monotonic_ns()  # down by now, at the latest (`ip` may take a while to run)
    time.sleep(OUTAGE_S)  # the outage is the scenario
    hosts.set_link("topside", up=True)
    t_up = time.monotonic_ns()

    back = seen.wait_for("A", lambda a: a.stamp_ns > t_up and any(a.values), timeout=20)
    again = seen.wait_for("S", lambda s: s.stamp_ns > back.stamp_ns and settled(s), timeout=40)
    for p in (run.plant, run.controller, run.observer, run.router):
        assert p.proc.poll() is None, f"{p.argv} died:\n{p.output()}"
    assert run.plant.stop() == 0
    summary = run.summary_figures()

    applied = sorted(seen.seen["A"], key=lambda a: a.stamp_ns)
    # the last wrench to reach the vehicle side: sent before the pull, it may still have been on
    # its way (the observer gets it when the plant does, from the same router)
    quiet = max([t_down] + [w.rx_ns for w in seen.seen["W"] if w.rx_ns < t_up])
    out = [a for a in applied if quiet <= a.stamp_ns < t_up]
    first_zero = next(a for a in out if not any(a.values))
    # the watchdog's bound: no wrench for wrench_timeout -> zero, then zero until the link is back
    cut = quiet + int((WRENCH_TIMEOUT_S + 0.05) * 1e9)
    while_down = [a for a in out if a.stamp_ns >= cut]
    states = [s for s in seen.seen["S"] if t_pull <= s.stamp_ns <= again.stamp_ns]
    worst = max(attitude_error_deg(s) for s in states)
    worst_pos = max(position_error_m(s) for s in states)
    answered = np.array(sorted(w.stamp_ns for w in seen.seen["W"]))
    gap_ms = float(np.diff(answered).max()) / 1e6
    zero_ms = (first_zero.stamp_ns - quiet) / 1e6
    back_ms = (back.stamp_ns - t_up) / 1e6
    nonzero = sum(1 for a in while_down if any(a.values))
    s = summary
    print(f"\n[netns] pitch90 over a router, {RATE_HZ:g} Hz realtime, topside and vehicle in "
          f"namespaces: settled (< 0.5 deg, < 2 cm) {settle_s:.1f} s after start\n"
          f"  cable pulled {OUTAGE_S:g} s (`ip link set down` took {(t_down - t_pull) / 1e6:.0f} "
          f"ms; the last wrench reached the vehicle {(quiet - t_down) / 1e6:.0f} ms after): zero "
          f"thrust {zero_ms:.0f} ms after that wrench (watchdog {WRENCH_TIMEOUT_S * 1e3:.0f} ms); "
          f"{len(while_down)} applied wrenches seen while out, {nonzero} non-zero\n"
          f"  thrust back {back_ms:.0f} ms after the cable is back; worst errors {worst:.1f} deg, "
          f"{worst_pos * 100:.1f} cm; settled again {(again.stamp_ns - t_up) / 1e9:.1f} s after\n"
          f"  controller's largest stamp gap {gap_ms:.0f} ms (its dt clamped to "
          f"{5 * PERIOD_MS:.0f} ms)\n"
          f"  plant summary: zero_thrust_periods {s['zero_thrust_periods']}, late_periods "
          f"{s['late_periods']}, steps {s['steps']}, stale_wrenches {s['stale_wrenches']}, "
          f"rejected {s['rejected_total']}, latency p50/p99 {s['latency_us_p50']:.0f}/"
          f"{s['latency_us_p99']:.0f} us")  # fmt: skip
    within("zero thrust after the last wrench", zero_ms, WRENCH_TIMEOUT_S * 1e3, 50.0)
    within("last wrench after the link went down", (quiet - t_down) / 1e6, 0.0, 500.0)
    # zero from just after the watchdog fired to just before the cable was back; a starved
    # plant skips periods rather than bursting (so the count is allowed some slack)
    assert not any(any(a.values) for a in while_down)
    within("first zero wrench seen after the cut", (while_down[0].stamp_ns - cut) / 1e6, 0.0, 50.0)
    within("last zero wrench seen before the cable was back",
           (t_up - while_down[-1].stamp_ns) / 1e6, 0.0, 50.0)  # fmt: skip
    assert len(while_down) >= 0.8 * (t_up - cut) / 1e9 * RATE_HZ
    assert summary["zero_thrust_periods"] >= 0.8 * (OUTAGE_S - WRENCH_TIMEOUT_S) * RATE_HZ
    within("thrust back after the cable is back", back_ms, 0.0, 3000.0)
    assert worst > 5.0  # the outage really cost control: the vehicle tipped back towards level
    assert gap_ms >= OUTAGE_S * 1e3 - 100  # the controller saw the hole (and clamped its dt)
    assert summary["rejected_total"] == 0
    assert run.observer_rejections() == []


SETTINGS = {
    "none": Impairment(),
    "light": Impairment(delay_ms=20, jitter_ms=5, loss=0.02, stall_ms=60),
    "heavy": Impairment(
        delay_ms=50, jitter_ms=20, loss=0.05, stall_ms=200, cut_every_s=2.0, cut_ms=300
    ),
}
"""Per direction of the topside link. A proxy's "lost" chunk arrives stall_ms late (a TCP
retransmission); "heavy" also drops the connection every 2 s for 0.3 s (proxy only)."""


@pytest.mark.parametrize("setting", list(SETTINGS))
def test_delay_jitter_and_loss_degrade_gracefully(setting: str, hosts: Hosts, ps: Procs,
                                                  tmp_path: Path) -> None:  # fmt: skip
    imp = SETTINGS[setting]
    steps = 600
    run = start_loop(hosts, ps, tmp_path, steps=steps, impairment=imp)
    assert run.plant.proc.wait(60) == 0, run.plant.output()
    assert run.controller.proc.poll() is None, run.controller.output()
    summary = run.summary_figures()
    seen = run.seen
    answered = np.array(sorted(w.stamp_ns for w in seen.seen["W"]))
    dt_ms = np.diff(answered) / 1e6
    clamped = int(np.sum(dt_ms > 5 * PERIOD_MS) + np.sum(dt_ms < 0.2 * PERIOD_MS))
    states = sorted(seen.seen["S"], key=lambda s: s.stamp_ns)
    errors = np.array([attitude_error_deg(s) for s in states])
    final_deg = float(np.median(errors[-int(RATE_HZ) :]))  # over the last 1 s
    outside = np.flatnonzero(errors >= 1.0)  # settled: within 1 deg from then on
    settled_s = (None if outside[-1] == len(states) - 1
                 else (states[outside[-1] + 1].stamp_ns - states[0].stamp_ns) / 1e9)  # fmt: skip
    extra, proxy_stats = "", {}
    if run.proxy is not None:
        assert run.proxy.stop() == 0
        line = run.proxy.wait_line("^proxy stats ")
        proxy_stats = json.loads(line.split(" ", 2)[2])
        extra = (f"; proxy: {proxy_stats['stalls']} stalled chunks of {proxy_stats['chunks']}, "
                 f"{proxy_stats['cuts']} cuts, {proxy_stats['refused']} refused "
                 "reconnects")  # fmt: skip
    print(f"\n[netns] {setting} ({run.link}: {imp.delay_ms:g} +- {imp.jitter_ms:g} ms each way, "
          f"loss {imp.loss * 100:g} %, cuts every {imp.cut_every_s:g} s for {imp.cut_ms:g} ms): "
          f"{summary['steps']} states at {summary['rate_hz']:.1f} Hz; late_periods "
          f"{summary['late_periods']}, zero_thrust_periods {summary['zero_thrust_periods']}, "
          f"wrenches {summary['wrenches']}, stale {summary['stale_wrenches']}; latency p50/p99/max "
          f"{summary['latency_us_p50'] / 1e3:.1f}/{summary['latency_us_p99'] / 1e3:.1f}/"
          f"{summary['latency_us_max'] / 1e3:.1f} ms; controller dt clamped {clamped} times (max "
          f"stamp gap {dt_ms.max():.0f} ms); attitude within 1 deg for good "
          f"{'never' if settled_s is None else f'from {settled_s:.1f} s'}, median error over the "
          f"last 1 s {final_deg:.2f} deg{extra}")  # fmt: skip
    # no crash, the plant kept its clock, nothing malformed anywhere
    assert summary["steps"] == steps + 1
    assert summary["rate_hz"] == pytest.approx(RATE_HZ, rel=0.1)
    assert summary["rejected_total"] == 0
    assert run.observer_rejections() == []
    assert np.isfinite([s.values for s in seen.seen["S"]]).all()
    p50_ms = summary["latency_us_p50"] / 1e3
    if setting == "none":
        assert p50_ms < 10.0
        assert final_deg < 0.5
    elif setting == "light":
        assert p50_ms >= 2 * (imp.delay_ms - imp.jitter_ms)  # the delay really is in the path
        assert final_deg < 1.0  # 45 ms of round trip: still converges
    else:  # degraded: the plant's watchdog and the controller's dt clamp do their work
        assert p50_ms >= 2 * (imp.delay_ms - imp.jitter_ms)
        assert summary["late_periods"] >= steps // 2
        if run.link == "proxy":  # each 0.3 s cut: stale wrench -> zero thrust, lost states -> clamp
            assert summary["zero_thrust_periods"] >= 20
            assert clamped >= 1


def test_impairments_as_netem_specs() -> None:
    assert SETTINGS["none"].netem() == ["delay", "0ms"]
    assert SETTINGS["light"].netem() == ["delay", "20ms", "5ms", "loss", "2%"]
    assert SETTINGS["heavy"].netem() == ["delay", "50ms", "20ms", "loss", "5%"]
    assert SETTINGS["heavy"].args()[-4:] == ["--cut-every-s", "2.0", "--cut-ms", "300"]
