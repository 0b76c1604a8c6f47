"""Faults of the recorder in realtime mode: kill -9 and SIGSTOP, the loop undisturbed.

plant-service (100 Hz realtime), dp-service and the recorder run as separate processes on
loopback, connected as ``hil run`` connects them (the services dial the rendezvous, the test's
session, and the recorder's own listener). Across each fault the test measures, from its own
subscriptions: the longest gap between states (by receive time and by stamp), the states that
got no wrench, and the applied wrenches that were zero; and, from the plant's summary at the
end, its late and zero-thrust periods. The recorded keys are reliable with congestion control
BLOCK, so a recorder that stops reading could hold the publishers' puts back: the SIGSTOP case
measures that the loop does not stall (the 1 s lease closes the link to the stopped recorder
long before the publishers' queues and socket buffers fill at this traffic: 1 MiB each way,
``runtime.session.SOCKET_BUFFER_BYTES``; Linux's loopback defaults filled in about 0.6 s).
Each test prints the figures it measured.
"""

from __future__ import annotations

import json
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from support import SLACK, Alive, Inbox, Net, Service, within

from interfaces.messages import Setpoint, VehicleState, Wrench
from runtime.session import free_tcp_port

pytestmark = pytest.mark.integration

RATE_HZ = 100.0
PERIOD_MS = 1e3 / RATE_HZ
LEASE_S = 1.0
FLUSH_S = 0.5


@dataclass
class Loop:
    """The running loop: processes, the test's inboxes, the recorder's endpoint."""

    ctrl: Service
    plant: Service
    states: Inbox
    wrenches: Inbox
    applied: Inbox
    rec_endpoint: str
    summary: Path


@dataclass(frozen=True)
class Window:
    """What the loop did between two stamps (ns, the plant's monotonic clock)."""

    n_states: int
    span_ms: float
    max_rx_gap_ms: float
    max_stamp_gap_ms: float
    unanswered: int
    zero_applied: int
    unanswered_at_ms: tuple[float, ...] = ()

    def line(self) -> str:
        return (f"{self.n_states} states over {self.span_ms:.0f} ms, longest gap "
                f"{self.max_rx_gap_ms:.1f} ms received / {self.max_stamp_gap_ms:.1f} ms stamped, "
                f"{self.unanswered} without a wrench "
                f"{[round(t) for t in self.unanswered_at_ms]} ms in, "
                f"{self.zero_applied} zero applied wrenches")  # fmt: skip


def _recorder(spawn: Callable[..., Service], net: Net, out: Path, listen: str) -> Service:
    return spawn("recordings.recorder", "-o", str(out), "-n", net.keys.namespace,
                 "--connect", net.endpoint, "--listen", listen)  # fmt: skip


def _start_loop(spawn: Callable[..., Service], net: Net, session: Any, alive: Alive,
                inbox: Callable[..., Inbox], tmp_path: Path) -> tuple[Loop, Service]:  # fmt: skip
    rec_endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    rec = _recorder(spawn, net, tmp_path / "first.mcap", rec_endpoint)
    alive.wait("recorder")
    states = inbox(net.keys.state, VehicleState.from_bytes)
    wrenches = inbox(net.keys.wrench, Wrench.from_bytes)
    applied = inbox(net.keys.applied_wrench, Wrench.from_bytes)
    summary = tmp_path / "plant-summary.json"
    ctrl = spawn("dp_service", *net.controller_args(), "--connect", rec_endpoint)
    plant = spawn("plant_service", *net.vehicle_args(), "--connect", rec_endpoint, "--mode",
                  "realtime", "--rate", str(RATE_HZ), "--summary", str(summary))  # fmt: skip
    alive.wait("controller")
    alive.wait("plant")
    # 1 m deeper than the start: the heave thrusters stay busy while the loop is healthy
    session.put(net.keys.setpoint, Setpoint(stamp_ns=0, eta_d=[0, 0, 1.0, 1, 0, 0, 0]).to_bytes())
    applied.wait_for(lambda w: abs(float(w.tau[2])) > 5.0)
    return Loop(ctrl, plant, states, wrenches, applied, rec_endpoint, summary), rec


def _until(box: Inbox, t_to: int) -> list[tuple[int, Any]]:
    """(receive time, message) of ``box`` up to and including the first stamped >= ``t_to``."""
    got = []
    while True:
        t, m = box.next()
        got.append((t, m))
        if m.stamp_ns >= t_to:
            return got


def _window(loop: Loop, t_from: int, t_to: int) -> Window:
    """What the loop did over the states stamped in [t_from, t_to]: waits on the messages until a
    state stamped >= ``t_to`` and its answers have arrived (no sleep)."""
    states = [(t, s.stamp_ns) for t, s in _until(loop.states, t_to) if s.stamp_ns >= t_from]
    last = states[-1][1]
    answered = {w.stamp_ns for _, w in _until(loop.wrenches, last)}
    zero = sum(1 for _, w in _until(loop.applied, last)
               if w.stamp_ns >= t_from and not np.any(w.tau))  # fmt: skip
    rx = np.array([t for t, _ in states])
    stamps = np.array([s for _, s in states])
    missing = tuple(float(s - stamps[0]) / 1e6 for s in stamps if s not in answered)
    return Window(len(stamps), float(stamps[-1] - stamps[0]) / 1e6, float(np.diff(rx).max()) / 1e6,
                  float(np.diff(stamps).max()) / 1e6, len(missing), zero, missing)  # fmt: skip


def _drain(box: Inbox) -> None:
    while not box.q.empty():
        box.next()


def _summary(loop: Loop) -> dict[str, Any]:
    """Stop the services (SIGINT: the plant writes its summary) and read the plant's figures."""
    loop.plant.signal(signal.SIGINT)
    assert loop.plant.wait() == 0
    loop.ctrl.signal(signal.SIGINT)
    loop.ctrl.wait()
    return dict(json.loads(loop.summary.read_text()))


def _recorded(path: Path, topic: str) -> tuple[list[int], list[int], bool]:
    """(log times, publish times, finished?) of ``topic`` with mcap's stream reader, which reads a
    file cut off by SIGKILL up to where it stops."""
    from mcap.exceptions import EndOfFile
    from mcap.records import Channel, DataEnd, Message
    from mcap.stream_reader import StreamReader

    log_t: list[int] = []
    pub_t: list[int] = []
    cid = None
    done = False
    with path.open("rb") as f:
        try:
            for r in StreamReader(f).records:
                if isinstance(r, Channel) and r.topic == topic:
                    cid = r.id
                elif isinstance(r, Message) and r.channel_id == cid:
                    log_t.append(r.log_time)
                    pub_t.append(r.publish_time)
                elif isinstance(r, DataEnd):
                    done = True
        except (EndOfFile, ValueError, EOFError):
            assert not done
    return log_t, pub_t, done


def _assert_undisturbed(w: Window, seconds: float) -> None:
    assert w.span_ms >= 0.95 * seconds * 1e3
    assert w.n_states >= 0.95 * w.span_ms / PERIOD_MS  # every period had its state
    # the plant's puts were never held back: one period, and a busy machine's hiccup (a put
    # held by a stopped reader lasts until the lease closes its link, 1 s). Stamped by the
    # plant as it publishes: a held put delays the next stamp. The gaps in this process's own
    # receipt are not bounded (in Window.line): beside two busy processes this process alone
    # was once starved for 790 ms while every stamp came on time.
    within("longest gap between state stamps", w.max_stamp_gap_ms, PERIOD_MS, 4 * PERIOD_MS)
    assert w.unanswered == 0, w.line()  # the controller answered every state
    # and the thrusters went to zero only if the machine starved the loop past the watchdog (a
    # put held back by a stopped reader would zero it for the rest of the fault)
    within("zero applied wrenches", w.zero_applied, 0, 2, "periods")


def _assert_plant_steady(summary: dict[str, Any]) -> None:
    """The plant's own count over the run: a stalled loop would show zero-thrust periods, as
    many as it stalled for. Late periods (the answer after the next state was due) are the
    shared machine's noise and not bounded (they are printed): a few in a thousand on an idle
    machine, 21 % once over a whole run beside two busy processes while every window's checks
    held."""
    within("zero-thrust periods", summary["zero_thrust_periods"], 0, 3, "periods")


def test_recorder_kill_9_leaves_the_loop_alone_and_a_new_recorder_rejoins(
    spawn: Callable[..., Service], net: Net, session: Any, alive: Alive,
    inbox: Callable[..., Inbox], tmp_path: Path,
) -> None:  # fmt: skip
    loop, rec = _start_loop(spawn, net, session, alive, inbox, tmp_path)
    topic = "/" + net.keys.state
    # a second of recording, then the kill: the flush interval bounds what is lost
    _drain(loop.states)
    t_kill = loop.states.wait_for(lambda s: True)[1].stamp_ns + int(1.0e9)
    loop.states.wait_for(lambda s: s.stamp_ns >= t_kill)
    wall_kill = time.time_ns()
    t0 = time.monotonic_ns()
    rec.signal(signal.SIGKILL)
    assert rec.wait(10) == -signal.SIGKILL
    alive.wait("recorder", present=False, timeout=10)
    gone_ms = (time.monotonic_ns() - t0) / 1e6
    during = _window(loop, t0, t0 + int(1.5e9))
    log_t, pub_t, done = _recorded(tmp_path / "first.mcap", topic)
    lost_ms = (wall_kill - log_t[-1]) / 1e6
    # a new recorder process, same namespace and endpoint; the services keep running
    t_restart = time.monotonic_ns()
    rec2 = _recorder(spawn, net, tmp_path / "second.mcap", loop.rec_endpoint)
    alive.wait("recorder", timeout=20)
    rejoin_ms = (time.monotonic_ns() - t_restart) / 1e6
    # the services redial the endpoint (retry period <= 1 s): wait until they reach it
    after = _window(loop, time.monotonic_ns(), time.monotonic_ns() + int(2.5e9))
    rec2.signal(signal.SIGINT)
    assert rec2.wait(30) == 0
    _, pub2, done2 = _recorded(tmp_path / "second.mcap", topic)
    summary = _summary(loop)
    periods2 = np.diff(pub2) / 1e6
    print(f"\nrecorder kill -9: token gone after {gone_ms:.0f} ms; loop across the kill: "
          f"{during.line()}; the killed file ({'finished' if done else 'cut off'}) holds "
          f"{len(pub_t)} states, the last received {lost_ms:.0f} ms before the kill (flush "
          f"{FLUSH_S * 1e3:.0f} ms); a new recorder live after {rejoin_ms:.0f} ms recorded "
          f"{len(pub2)} states, stamp steps median {np.median(periods2):.2f} ms max "
          f"{periods2.max():.2f} ms; after: {after.line()}; plant summary: "
          f"{summary['late_periods']} late, {summary['zero_thrust_periods']} zero-thrust of "
          f"{summary['steps']} periods")  # fmt: skip
    # the socket closes with the process: at once, no lease wait
    within("recorder token gone after kill -9", gone_ms, 0.0, 200.0)
    _assert_undisturbed(during, 1.5)
    _assert_undisturbed(after, 2.5)
    assert not done and len(pub_t) >= 0.5 * RATE_HZ  # what was flushed is readable
    assert pub_t == sorted(pub_t)  # and has no holes
    within("longest hole in the killed file", np.diff(pub_t).max() / 1e6, PERIOD_MS, 4 * PERIOD_MS)
    assert lost_ms >= 0.0
    within("unflushed tail of the killed file", lost_ms, FLUSH_S * 1e3, 250.0)
    assert done2 and len(pub2) >= RATE_HZ  # the new recorder records the running loop
    assert np.median(periods2) == pytest.approx(PERIOD_MS, abs=SLACK * 0.5)
    # once it gets the stream, it gets all of it
    within("longest stamp step the new recorder recorded", periods2.max(), PERIOD_MS, 4 * PERIOD_MS)
    _assert_plant_steady(summary)


def test_recorder_sigstop_3s_does_not_stall_the_loop_and_it_rejoins(
    spawn: Callable[..., Service], net: Net, session: Any, alive: Alive,
    inbox: Callable[..., Inbox], tmp_path: Path,
) -> None:  # fmt: skip
    loop, rec = _start_loop(spawn, net, session, alive, inbox, tmp_path)
    topic = "/" + net.keys.state
    _drain(loop.states)
    loop.states.wait_for(lambda s: True)
    t0 = time.monotonic_ns()
    rec.signal(signal.SIGSTOP)
    alive.wait("recorder", present=False, timeout=10)
    gone_ms = (time.monotonic_ns() - t0) / 1e6
    # the stop lasts until the plant has stamped 3 s of states past it
    during = _window(loop, t0, t0 + int(3.0e9))
    rec.signal(signal.SIGCONT)
    t_cont = time.monotonic_ns()
    alive.wait("recorder", timeout=20)
    back_ms = (time.monotonic_ns() - t_cont) / 1e6
    after = _window(loop, time.monotonic_ns(), time.monotonic_ns() + int(2.0e9))
    rec.signal(signal.SIGINT)
    assert rec.wait(30) == 0
    _, pub_t, done = _recorded(tmp_path / "first.mcap", topic)
    summary = _summary(loop)
    pub = np.array(pub_t)
    steps = np.diff(pub) / 1e6
    hole = int(np.argmax(steps))
    resumed = pub[pub >= t_cont]
    print(f"\nrecorder SIGSTOP 3 s: token gone after {gone_ms:.0f} ms (lease "
          f"{LEASE_S * 1e3:.0f} ms), back {back_ms:.0f} ms after SIGCONT; loop during the stop: "
          f"{during.line()}; after: {after.line()}; the file holds {len(pub)} states, one hole "
          f"of {steps[hole]:.0f} ms from {(pub[hole] - t0) / 1e6:.0f} ms after the stop "
          f"(the link the lease closed), {len(resumed)} states after SIGCONT; plant summary: "
          f"{summary['late_periods']} late, {summary['zero_thrust_periods']} zero-thrust of "
          f"{summary['steps']} periods")  # fmt: skip
    within("recorder token gone after SIGSTOP", gone_ms, LEASE_S * 1e3, LEASE_S * 1e3)
    _assert_undisturbed(during, 3.0)  # the stopped recorder never held the plant's puts back
    _assert_undisturbed(after, 2.0)
    assert done  # the same recorder resumed and finished its file on SIGINT
    assert len(resumed) >= 1.5 * RATE_HZ  # and it records the stream again after SIGCONT
    within("longest stamp step recorded after SIGCONT", np.diff(resumed).max() / 1e6, PERIOD_MS,
           4 * PERIOD_MS)  # fmt: skip
    _assert_plant_steady(summary)
