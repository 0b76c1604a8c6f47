"""``hil play``: a recording republished onto Zenoh, in order, at its timing or faster."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from support import Net, deadline

from interfaces.messages import VehicleState, Wrench
from recordings.play import load_plan
from recordings.recording import load_recording

pytestmark = pytest.mark.integration


def _play(net: Net, *args: str) -> subprocess.CompletedProcess[str]:
    """``hil play ARGS``; its waits for subscribers and for a role take the suite's slack (a
    test's own ``--wait-subscribers`` or ``--wait-timeout`` comes later and wins)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    waits = ["--wait-subscribers", f"{deadline(2.0):g}", "--wait-timeout", f"{deadline(30.0):g}"]
    cmd = [sys.executable, "-m", "hil", "play", *waits, *args, "--connect", net.endpoint]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=deadline(120),
                          check=False)  # fmt: skip


def test_play_republishes_every_received_key_in_order(
    net: Net, session: Any, inbox: Any, reference_files: list[Path]
) -> None:
    path = next(p for p in reference_files if p.stem == "pitch90")
    ns = net.keys
    everything: list[str] = []
    sub = session.declare_subscriber(ns.all, lambda s: everything.append(str(s.key_expr)))
    states = inbox(ns.state, VehicleState.from_bytes)
    wrenches = inbox(ns.wrench, Wrench.from_bytes)
    statuses = inbox(ns.controller_status, bytes)
    applied = inbox(ns.applied_wrench, bytes)
    res = _play(net, str(path), "--rate", "inf", "--namespace", ns.namespace)
    assert res.returncode == 0, res.stdout + res.stderr
    rec = load_recording(path)
    got_states = [states.next(10)[1] for _ in range(3001)]
    assert [s.stamp_ns for s in got_states] == rec.state_stamp_ns.tolist()
    for s, t, e, n in zip(got_states, rec.state_stamp_ns, rec.eta, rec.nu, strict=True):
        assert s == VehicleState(stamp_ns=int(t), eta=e, nu=n)
    got_wrenches = [wrenches.next(10)[1].stamp_ns for _ in range(3001)]
    assert got_wrenches == rec.wrench_stamp_ns.tolist()
    n_status = rec.count(rec.keys.controller_status)
    n_applied = rec.count(rec.keys.applied_wrench)
    assert n_status == 1500
    assert len([statuses.next(10) for _ in range(n_status)]) == n_status
    assert len([applied.next(10) for _ in range(n_applied)]) == n_applied
    sub.undeclare()
    # not /tf, /tf_static, the scheduled setpoint or the liveliness log: the recorder derived those
    expected = {ns.state, ns.wrench, ns.controller_status} | (
        {ns.applied_wrench} if n_applied else set()
    )
    assert set(everything) == expected
    assert (states.count, wrenches.count, statuses.count, applied.count) == (
        3001,
        3001,
        n_status,
        n_applied,
    )
    assert f"played {3001 + 3001 + n_status + n_applied} messages" in res.stdout


def test_play_keeps_the_recorded_timing_scaled_by_rate(
    net: Net, session: Any, inbox: Any, reference_files: list[Path]
) -> None:
    path = next(p for p in reference_files if p.stem == "current")
    _, plan = load_plan(path, namespace=net.keys.namespace, keys=["hil/bluerov2/state"])
    span_s = (plan[-1][0] - plan[0][0]) / 1e9
    assert len(plan) == 2001 and {k for _, _, k, _ in plan} == {net.keys.state}
    states = inbox(net.keys.state, VehicleState.from_bytes)
    res = _play(
        net, str(path), "--rate", "10", "-n", net.keys.namespace, "--topics", "hil/bluerov2/state"
    )
    assert res.returncode == 0, res.stderr
    wall = float(res.stdout.split("played 2001 messages in ")[1].split(" s")[0])
    assert wall >= 0.95 * span_s / 10  # never faster than asked
    got = [states.next(10)[1].stamp_ns for _ in range(2001)]
    assert got == [k * 10_000_000 for k in range(2001)]


def test_play_waits_for_a_role_and_gives_up_clearly(
    net: Net, session: Any, reference_files: list[Path]
) -> None:
    res = _play(
        net,
        str(reference_files[0]),
        "-n",
        net.keys.namespace,
        "--wait-for",
        "controller",
        "--wait-timeout",
        "0.3",
    )
    assert res.returncode == 1
    assert f"no {net.keys.alive('controller')} within 0.3 s" in res.stderr
    token = session.liveliness().declare_token(net.keys.alive("controller"))
    res = _play(
        net,
        str(reference_files[0]),
        "-n",
        net.keys.namespace,
        "--wait-for",
        "controller",
        "--rate",
        "inf",
        "--topics",
        "hil/bluerov2/wrench",
    )
    token.undeclare()
    assert res.returncode == 0 and "played 2001 messages" in res.stdout
    bad = _play(net, str(reference_files[0]), "--rate", "0")
    assert bad.returncode == 2 and "--rate: expected a speed factor > 0" in bad.stderr


def test_play_waits_for_a_subscriber_that_comes_after_it_connected(
    net: Net, session: Any, inbox: Any, reference_files: list[Path]
) -> None:
    # A put made before a peer's subscriber declaration has arrived reaches nobody: play must not
    # start until the key has a subscriber, or a running tool misses the head of the run.
    path = next(p for p in reference_files if p.stem == "current")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-m", "hil", "play", str(path), "--rate", "inf",
           "-n", net.keys.namespace, "--topics", "hil/bluerov2/state",
           "--wait-subscribers", "60", "--connect", net.endpoint]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()
        assert first == f"waiting up to 60 s for a subscriber of {net.keys.state}\n", first
        states = inbox(net.keys.state, VehicleState.from_bytes)
        out, err = proc.communicate(timeout=deadline(120))
    finally:
        proc.kill()
    assert proc.returncode == 0, out + err
    assert "played 2001 messages" in out and "no subscriber" not in err
    assert [states.next(10)[1].stamp_ns for _ in range(2001)] == [
        k * 10_000_000 for k in range(2001)
    ]


def test_play_names_the_keys_nobody_subscribes_to_and_plays_anyway(
    net: Net, session: Any, reference_files: list[Path]
) -> None:
    res = _play(net, str(reference_files[0]), "--rate", "inf", "-n", net.keys.namespace,
                "--topics", "hil/bluerov2/wrench", "--wait-subscribers", "0.3")  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert f"no subscriber within 0.3 s for {net.keys.wrench}; playing anyway" in res.stderr
    assert "played 2001 messages" in res.stdout
    bad = _play(net, str(reference_files[0]), "--wait-subscribers", "-1")
    assert bad.returncode == 2 and "--wait-subscribers: expected seconds >= 0" in bad.stderr


def test_play_gives_a_subscriber_that_is_behind_the_whole_run(
    net: Net, session: Any, reference_files: list[Path]
) -> None:
    # At --rate inf the subscriber is still reading when the last
    # put returns, and closing the session then lost the tail. Stall the reader mid-run for
    # 0.6 s (under its 1 s lease) so it is well behind when play finishes.
    path = next(p for p in reference_files if p.stem == "pitch90")
    got: list[int] = []
    done = threading.Event()

    def slow(sample: Any) -> None:
        got.append(VehicleState.from_bytes(bytes(sample.payload)).stamp_ns)
        if len(got) == 500:
            time.sleep(0.6)  # the stalled reader itself, not a wait of the test
        if len(got) == 3001:
            done.set()

    sub = session.declare_subscriber(net.keys.state, slow)
    res = _play(net, str(path), "--rate", "inf", "-n", net.keys.namespace,
                "--topics", "hil/bluerov2/state")  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert done.wait(deadline(10)), f"{len(got)} of 3001 states arrived"
    sub.undeclare()
    assert got == [k * 10_000_000 for k in range(3001)]
