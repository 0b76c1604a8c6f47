"""``hil view``: Foxglove's own client (@foxglove/ws-protocol under Node, with Foxglove's ROS 2
decoder) connects to the viewer of a running loop, subscribes, and decodes live states and /tf."""

from __future__ import annotations

import base64
import json
import math
import os
import re
import shutil
import signal
import socket
import struct
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from support import Alive, Inbox, Net, Service, deadline, within

from interfaces.messages import VehicleState, Wrench
from runtime.session import free_tcp_port

pytestmark = pytest.mark.integration

CLIENT = Path(__file__).with_name("view_client.cjs")
NODE_MODULES = Path(__file__).resolve().parents[2] / ".venv" / "node" / "node_modules"


def _client_missing() -> str | None:
    if shutil.which("node") is None:
        return "Node.js is not installed: the @foxglove/ws-protocol client needs `node`"
    if not (NODE_MODULES / "@foxglove" / "ws-protocol").is_dir():
        return f"@foxglove/ws-protocol is not installed in {NODE_MODULES} (`make test` does)"
    return None


def test_foxglove_client_decodes_live_states_and_tf(
    net: Net, spawn: Callable[..., Service]
) -> None:
    reason = _client_missing()
    if reason is not None:
        pytest.skip(reason)
    ns = net.keys.namespace
    port = free_tcp_port()
    # the viewer listens on the rendezvous port; the services connect to it
    viewer = spawn("recordings.view", "-n", ns, "--port", str(port), "--listen", net.endpoint)
    end = time.monotonic() + 30
    while "foxglove: ws://" not in viewer.log():  # the server is up: its one line on stdout
        assert time.monotonic() < end and viewer.proc.poll() is None, viewer.log()
        time.sleep(0.05)
    common = [*net.service_args(), "--scenario", "pitch90"]
    spawn("dp_service", *common, "--status-rate", "0")
    spawn("plant_service", *common, "--mode", "realtime", "--steps", "1500")
    env = dict(os.environ, NODE_PATH=str(NODE_MODULES))
    res = subprocess.run(
        ["node", str(CLIENT), f"ws://127.0.0.1:{port}", f"/{ns}/state,/tf,/tf_static", "1"],
        capture_output=True, text=True, env=env, timeout=120, check=False,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr + viewer.log()
    lines: list[dict[str, Any]] = [json.loads(x) for x in res.stdout.splitlines() if x.strip()]
    subscribed = {x["topic"]: x for x in lines if x["type"] == "subscribed"}
    assert subscribed[f"/{ns}/state"]["schemaName"] == "nav_msgs/msg/Odometry"
    assert {s["encoding"] for s in subscribed.values()} == {"cdr"}
    assert {s["schemaEncoding"] for s in subscribed.values()} == {"ros2msg"}
    states = [x["data"] for x in lines if x["type"] == "message" and x["topic"] == f"/{ns}/state"]
    assert states
    for m in states:
        assert (m["header"]["frame_id"], m["child_frame_id"]) == ("ned", "base_link_frd")
        q = m["pose"]["pose"]["orientation"]
        assert math.isclose(math.hypot(q["x"], q["y"], q["z"], q["w"]), 1.0, abs_tol=1e-9)
    tf = [x["data"] for x in lines if x["type"] == "message" and x["topic"] == "/tf"]
    assert tf[0]["transforms"][0]["child_frame_id"] in ("base_link_frd", "setpoint")
    static = [x["data"] for x in lines if x["type"] == "message" and x["topic"] == "/tf_static"]
    assert [(t["header"]["frame_id"], t["child_frame_id"]) for t in static[0]["transforms"]] == [
        ("map", "ned"), ("base_link_frd", "base_link")]  # fmt: skip


class StalledClient:
    """A Foxglove WebSocket client that subscribes to every channel advertised so far and then
    stops reading (a small receive buffer, so the server's side fills soon), until ``drain``.

    Written from the protocol (foxglove/ws-protocol's spec: text frames are JSON ``op``s; a
    binary frame ``0x01`` is message data: subscription id u32 LE, log time u64 LE, payload)."""

    def __init__(self, port: int, wanted: str, rcvbuf: int = 4096) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.sock.settimeout(deadline(10))
        self.sock.connect(("127.0.0.1", port))
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((
            f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
            "Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n").encode())  # fmt: skip
        self._buf = b""
        while b"\r\n\r\n" not in self._buf:
            self._buf += self._recv()
        head, self._buf = self._buf.split(b"\r\n\r\n", 1)
        assert head.startswith(b"HTTP/1.1 101"), head
        self.topics: dict[int, str] = {}  # subscription id -> topic
        channels: dict[int, str] = {}
        while wanted not in channels.values():  # the viewer advertises a key once it has one
            op, data = self.frame()
            if op == 1 and json.loads(data).get("op") == "advertise":
                channels.update({c["id"]: c["topic"] for c in json.loads(data)["channels"]})
        subs = [{"id": i, "channelId": c} for i, c in enumerate(channels)]
        self.topics = {i: channels[c] for i, c in enumerate(channels)}
        self._send_text(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def _recv(self) -> bytes:
        chunk = self.sock.recv(65536)
        if not chunk:
            msg = "the server closed the connection"
            raise ConnectionError(msg)
        return chunk

    def _need(self, n: int) -> bytes:
        while len(self._buf) < n:
            self._buf += self._recv()
        out, self._buf = self._buf[:n], self._buf[n:]
        return out

    def frame(self) -> tuple[int, bytes]:
        """The next frame (opcode, payload); the server does not fragment."""
        b0, b1 = self._need(2)
        n = b1 & 0x7F
        if n == 126:
            n = struct.unpack(">H", self._need(2))[0]
        elif n == 127:
            n = struct.unpack(">Q", self._need(8))[0]
        return b0 & 0x0F, self._need(n)

    def _send_text(self, text: str) -> None:
        data = text.encode()
        mask = os.urandom(4)
        n = len(data)
        head = bytes([0x81]) + (bytes([0x80 | n]) if n < 126 else
                                bytes([0x80 | 126]) + struct.pack(">H", n))  # fmt: skip
        body = bytes(b ^ mask[i % 4] for i, b in enumerate(data))
        self.sock.sendall(head + mask + body)

    def drain(self, until: Callable[[str, bytes], bool]) -> list[tuple[str, bytes]]:
        """Read again: every message (topic, payload) up to the first for which ``until`` holds."""
        got: list[tuple[str, bytes]] = []
        while True:
            op, data = self.frame()
            if op != 2 or data[0] != 0x01:
                continue
            (sub,) = struct.unpack_from("<I", data, 1)
            item = (self.topics[sub], data[13:])
            got.append(item)
            if until(*item):
                return got

    def close(self) -> None:
        self.sock.close()


RATE_HZ = 200.0
PERIOD_MS = 1e3 / RATE_HZ
RCVBUF = 4096
"""The stalled client's receive buffer (set, so Linux does not grow it)."""
BACKLOG = 1024
"""recordings.view.BACKLOG: what foxglove-sdk holds per client before it drops the oldest."""


def _states_until(box: Inbox, t_to: int) -> list[tuple[int, VehicleState]]:
    got = []
    while True:
        t, s = box.next()
        got.append((t, s))
        if s.stamp_ns >= t_to:
            return got


def _loop_window(states: Inbox, wrenches: Inbox, seconds: float) -> dict[str, float]:
    """What the loop did over the next ``seconds`` of states (stamps on the plant's monotonic
    clock, receive times on the test's): the longest gaps and the states left unanswered."""
    while not states.q.empty():
        states.next()
    t0 = states.next()[1].stamp_ns
    got = _states_until(states, t0 + int(seconds * 1e9))
    last = got[-1][1].stamp_ns
    answered = set()
    while last not in answered:
        answered.add(wrenches.next()[1].stamp_ns)
    stamps = np.array([s.stamp_ns for _, s in got])
    rx = np.array([t for t, _ in got])
    return {"states": len(got), "span_ms": float(stamps[-1] - stamps[0]) / 1e6,
            "max_stamp_gap_ms": float(np.diff(stamps).max()) / 1e6,
            "max_rx_gap_ms": float(np.diff(rx).max()) / 1e6,
            "unanswered": sum(1 for s in stamps[1:] if int(s) not in answered)}  # fmt: skip


@pytest.mark.parametrize(
    "stall_s",
    [5.0,
     # long enough to fill the server's socket buffer (Linux grows it up to 4 MiB) and the
     # backlog, so the server drops for the client
     pytest.param(40.0, marks=pytest.mark.soak)],
)  # fmt: skip
def test_a_viewer_client_that_reads_nothing_does_not_slow_the_loop(
    spawn: Callable[..., Service], net: Net, session: Any, alive: Alive,
    inbox: Callable[..., Inbox], tmp_path: Path, stall_s: float,
) -> None:  # fmt: skip
    """A realtime loop at 200 Hz, the viewer connected as ``hil run --foxglove`` connects it,
    and a Foxglove client that subscribes to everything and then reads nothing: the loop over
    the stall is measured against the same loop just before the client came (the viewer already
    serving it). The viewer's own queue stays short (the server, not the sender thread, holds
    what the client does not read); when the client reads again it gets what the server held
    for it, then the live stream. In the 5 s case that is everything (held in the server's
    socket buffer); over 40 s (soak) more than the buffers hold, and the server dropped. The
    loop's timing is checked over the 5 s stall only: over 40 s a loaded 2-core machine alone
    gives it gaps past these bounds (with no client: 64 ms stamp gaps and zero-thrust periods
    at a load average of 10)."""
    ns = net.keys.namespace
    port = free_tcp_port()
    view_ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    viewer = spawn("recordings.view", "-n", ns, "--port", str(port), "--connect", net.endpoint,
                   "--listen", view_ep)  # fmt: skip
    end = time.monotonic() + deadline(30)
    while "foxglove: ws://" not in viewer.log():
        assert time.monotonic() < end and viewer.proc.poll() is None, viewer.log()
        time.sleep(0.05)
    states = inbox(net.keys.state, VehicleState.from_bytes)
    wrenches = inbox(net.keys.wrench, Wrench.from_bytes)
    summary = tmp_path / "plant.json"
    args = [*net.service_args(), "--connect", view_ep, "--scenario", "pitch90"]
    ctrl = spawn("dp_service", *args, "--status-rate", "10")
    plant = spawn("plant_service", *args, "--mode", "realtime", "--rate", str(RATE_HZ),
                  "--steps", "none", "--summary", str(summary))  # fmt: skip
    alive.wait("controller")
    alive.wait("plant")
    before = _loop_window(states, wrenches, 1.5)
    client = StalledClient(port, f"/{ns}/state", RCVBUF)
    stall_from = time.monotonic_ns()
    during = _loop_window(states, wrenches, stall_s)
    stalled_s = (time.monotonic_ns() - stall_from) / 1e9
    live_from = states.next()[1].stamp_ns
    stale: list[int] = []

    def live(topic: str, payload: bytes) -> bool:
        if topic != f"/{ns}/state":
            return False
        stale.append(VehicleState.from_bytes(payload).stamp_ns)
        return stale[-1] >= live_from

    got = client.drain(live)
    client.close()
    plant.signal(signal.SIGINT)
    assert plant.wait() == 0, plant.log()
    ctrl.signal(signal.SIGINT)
    viewer.signal(signal.SIGINT)
    assert viewer.wait() == 0, viewer.log()
    fig = json.loads(summary.read_text())
    served = re.search(
        r"served (\d+) samples \((\d+) dropped, at most (\d+) queued\)", viewer.log()
    )
    assert served is not None, viewer.log()
    published = RATE_HZ * stalled_s
    held = sum(len(p) for _, p in got)
    hole_ms = float(np.diff(stale).max()) / 1e6
    print(f"\nloop before the client: {before}; while it read nothing ({stalled_s:.1f} s): "
          f"{during}; it then read {len(got)} messages ({held / 1e6:.2f} MB), {len(stale)} of "
          f"them states (of about {published:.0f} published over the stall), the longest stamp "
          f"step {hole_ms:.0f} ms; plant: {fig['late_periods']} late, "
          f"{fig['zero_thrust_periods']} zero-thrust of {fig['steps']}; viewer: "
          f"{served[0]}")  # fmt: skip
    if stall_s <= 10:  # the loop's own noise over 40 s of a loaded machine exceeds these
        for w in (before, during):
            assert w["states"] >= 0.95 * w["span_ms"] / PERIOD_MS  # every period had its state
            within("longest gap between state stamps", w["max_stamp_gap_ms"], PERIOD_MS,
                   4 * PERIOD_MS)  # fmt: skip
            within("longest gap between states received", w["max_rx_gap_ms"], PERIOD_MS,
                   4 * PERIOD_MS)  # fmt: skip
            assert w["unanswered"] == 0, w
        # the stalled client did not make the loop worse than it was without it, within the noise
        within("longest stamp gap, stalled vs before", during["max_stamp_gap_ms"],
               before["max_stamp_gap_ms"], 2 * PERIOD_MS)  # fmt: skip
        # (The plant's late periods count the whole run, client or not: 19 % at 200 Hz beside
        # two busy processes. What the client could change is bounded by the windows above.)
        within("zero-thrust periods", fig["zero_thrust_periods"], 0, 3, "periods")
    # the viewer's sender was never held by the client: its queue stayed short, none dropped
    assert int(served[2]) == 0
    within("the viewer's longest queue", int(served[3]), 0, 0.25 * RATE_HZ, "samples")
    # the client really did not read: the server held for it far more than its buffer
    assert held > 50 * RCVBUF
    assert stale[-1] >= live_from  # and it gets the live stream again
    if stall_s > 10:  # more than the buffers hold: the server dropped the oldest for it
        assert len(stale) < 0.8 * published, (len(stale), published)
        assert hole_ms > 0.2 * stalled_s * 1e3
