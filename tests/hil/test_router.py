"""hil.router: its settings and config, and the process (sessions logged, clean stop on signals)."""

from __future__ import annotations

import json
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from netns_support import Procs, procs

from hil.router import (
    DEFAULT_BLOCK_TIMEOUT_MS,
    DEFAULT_ROUTER_LISTEN,
    READY_MESSAGE,
    build_parser,
    router_command,
    router_config,
    router_settings,
)
from runtime.session import DEFAULT_LEASE_MS, SessionSettings, free_tcp_port, zenoh_config


def test_router_settings_are_router_mode_multicast_off_loopback_by_default() -> None:
    s = router_settings()
    assert (s.mode, s.multicast, s.listen, s.connect, s.lease_ms) == (
        "router", False, (DEFAULT_ROUTER_LISTEN,), (), DEFAULT_LEASE_MS)  # fmt: skip
    assert DEFAULT_ROUTER_LISTEN == "tcp/127.0.0.1:7447"


def test_router_config_sets_mode_lease_and_send_queue_wait() -> None:
    conf: Any = router_config(router_settings(["tcp/10.0.0.1:7447"], lease_ms=1500),
                              block_timeout_ms=250)  # fmt: skip
    assert json.loads(conf.get_json("mode")) == "router"
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/10.0.0.1:7447"]
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 1500
    wait = conf.get_json("transport/link/tx/queue/congestion_control/block/wait_before_close")
    assert json.loads(wait) == 250_000  # us
    default: Any = router_config(router_settings())
    wait = default.get_json("transport/link/tx/queue/congestion_control/block/wait_before_close")
    assert json.loads(wait) == DEFAULT_BLOCK_TIMEOUT_MS * 1000


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"listen": []}, "listen: expected at least one endpoint"),
    ({"lease_ms": 0}, "lease_ms: expected a positive number of ms, got 0"),
])  # fmt: skip
def test_router_settings_refuse_bad_values(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        router_settings(**kwargs)


def test_router_config_refuses_a_non_positive_block_timeout() -> None:
    match = "block_timeout_ms: expected a positive number of ms, got -1"
    with pytest.raises(ValueError, match=match):
        router_config(router_settings(), block_timeout_ms=-1)


def test_parser_and_command_line_agree() -> None:
    cmd = router_command(["tcp/10.1.1.1:7447", "tcp/10.1.2.1:7447"], connect=["tcp/10.9.9.9:7447"],
                         extra=["--lease-ms", "2000"])  # fmt: skip
    assert cmd[1:3] == ["-m", "hil.router"]
    args = build_parser().parse_args(cmd[3:])
    assert args.listen == ["tcp/10.1.1.1:7447", "tcp/10.1.2.1:7447"]
    assert args.connect == ["tcp/10.9.9.9:7447"]
    assert (args.lease_ms, args.block_timeout_ms) == (2000, DEFAULT_BLOCK_TIMEOUT_MS)


@pytest.fixture
def ps(tmp_path: Path) -> Iterator[Procs]:
    with procs(tmp_path) as p:
        yield p


@pytest.mark.integration
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_router_logs_sessions_and_stops_cleanly(sig: int, ps: Procs) -> None:
    import zenoh

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = ps.start("router", router_command([endpoint]))
    router.wait_line(READY_MESSAGE)
    client: Any = zenoh_config(SessionSettings(mode="client", listen=(), connect=(endpoint,)))
    with zenoh.open(client) as s:
        zid = str(s.info.zid())
        assert len(s.info.routers_zid()) == 1
        router.wait_line(f"session joined: client {zid} \\(1 connected\\)")
    router.wait_line(f"session left: client {zid} after [0-9.]+ s \\(0 connected\\)")
    router.signal(sig)
    assert router.proc.wait(10) == 0
    router.wait_line("router stopping: 1 sessions joined, 1 left, 0 still connected")


@pytest.mark.integration
def test_router_with_a_missing_config_file_exits_2(ps: Procs, tmp_path: Path) -> None:
    missing = tmp_path / "nope.json5"
    router = ps.start("router", router_command([f"tcp/127.0.0.1:{free_tcp_port()}"],
                                               extra=["--zenoh-config", str(missing)]))  # fmt: skip
    assert router.proc.wait(20) == 2
    router.wait_line(f"router: --zenoh-config {missing}: not found")


@pytest.mark.integration
def test_a_client_started_before_its_router_waits_for_it_and_joins(ps: Procs) -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    ctrl = ps.module("dp-service", "dp_service", "--namespace", "hil/early", "--zenoh-mode",
                     "client", "--connect", endpoint)  # fmt: skip
    ctrl.wait_line("no router answers yet .*; retrying every 0.2 s until one does")
    assert ctrl.proc.poll() is None
    router = ps.start("router", router_command([endpoint]))
    router.wait_line(READY_MESSAGE)
    ctrl.wait_line("router answered after [0-9.]+ s")
    ctrl.wait_line("controller up on hil/early")
    router.wait_line("session joined: client")
    ctrl.signal(signal.SIGINT)
    assert ctrl.proc.wait(10) == 0


@pytest.mark.integration
def test_a_client_waiting_for_its_router_stops_cleanly_on_a_signal(ps: Procs) -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    plant = ps.module("plant-service", "plant_service", "--zenoh-mode", "client", "--connect",
                      endpoint)  # fmt: skip
    plant.wait_line("no router answers yet")
    plant.signal(signal.SIGTERM)
    assert plant.proc.wait(10) == 0
