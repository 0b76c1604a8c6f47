"""``hil view``: Foxglove's own client (@foxglove/ws-protocol under Node, with Foxglove's ROS 2
decoder) connects to the viewer of a running loop, subscribes, and decodes live states and /tf."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from support import Net, Service

from interfaces.session import free_tcp_port

pytestmark = pytest.mark.integration

CLIENT = Path(__file__).with_name("view_client.cjs")
NODE_MODULES = Path(__file__).resolve().parents[2] / ".venv" / "node" / "node_modules"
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
