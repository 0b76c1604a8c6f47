"""A Zenoh router process: the rendezvous of a run that spans hosts (topside, vehicle, ...).

``python -m hil.router --listen tcp/192.168.2.1:7447`` opens a Zenoh session in router mode,
multicast scouting off, on the given endpoints, logs every session that joins or leaves (its
Zenoh id, whether it is a client, peer or router, and the link's addresses), and runs until
SIGINT or SIGTERM, then closes the session and exits 0.

The services connect to it as clients, ``--zenoh-mode client --connect tcp/ROUTER:PORT``: each
keeps one TCP connection, to the router, and listens on nothing. (Peers assume they can reach one
another: in the network-namespace test, peers on two hosts with no route between them never saw
each other's liveliness through the router; clients did at once.) The router drops a session
whose send queue stays full for ``--block-timeout-ms`` (200 ms), so one dead link cannot stall
the others (see DEFAULT_BLOCK_TIMEOUT_MS). The default listener is loopback only: a router
reachable from other hosts has to be asked for.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any, Final

from interfaces.errors import ConfigError
from runtime import cli
from runtime.session import DEFAULT_LEASE_MS, SessionSettings, open_session, zenoh_config

__all__ = [
    "DEFAULT_BLOCK_TIMEOUT_MS",
    "DEFAULT_ROUTER_LISTEN",
    "DESCRIPTION",
    "READY_MESSAGE",
    "Router",
    "add_arguments",
    "build_parser",
    "main",
    "router_command",
    "router_config",
    "router_settings",
    "run",
]

log = logging.getLogger("router")

DEFAULT_ROUTER_LISTEN: Final = "tcp/127.0.0.1:7447"
"""Loopback, Zenoh's usual port: nothing listens on another address unless configured."""

DEFAULT_BLOCK_TIMEOUT_MS: Final = 200
"""How long the router waits for room in a session's full send queue before it drops that session.

The services publish state and wrench with congestion control BLOCK, and a router forwards a
sample with its sender's QoS: while one host's link is down its queue fills (in about 0.7 s at
100 Hz), and every sample for it then holds up the router's routing for all the others. Zenoh's
default wait is 5 s, which froze every session of the router for 5 s in the 2 s cable-pull test
(the vehicle's own sessions timed out too); 200 ms bounds that stall to 0.2 s, once per outage."""

READY_MESSAGE: Final = "router up"
"""Logged with the Zenoh id and the endpoints once the listeners are open; launchers wait on it."""

DESCRIPTION: Final = (
    "Zenoh router for runs that span hosts: services on the topside and vehicle computers "
    "connect to it (--zenoh-mode client --connect tcp/ROUTER:PORT) instead of to each other. "
    "Multicast scouting is off; every session that joins or leaves is logged. Runs until SIGINT "
    "or SIGTERM."
)


def router_settings(
    listen: Sequence[str] = (DEFAULT_ROUTER_LISTEN,),
    *,
    connect: Sequence[str] = (),
    config_file: str | None = None,
    lease_ms: int | None = DEFAULT_LEASE_MS,
) -> SessionSettings:
    """The SessionSettings of a router: router mode, multicast off, these endpoints.

    Args:
        listen: endpoints to listen on, e.g. ``tcp/10.0.1.1:7447``; at least one.
        connect: other routers to connect to (a routed backbone); usually none.
        config_file: optional JSON5 Zenoh config applied first.
        lease_ms: transport lease, ms: a host that went silent (cable pulled, process frozen) is
            dropped, and its liveliness tokens with it, after this long.

    Raises:
        ValueError: if ``listen`` is empty or ``lease_ms`` is not positive.
    """
    if not listen:
        msg = "listen: expected at least one endpoint such as 'tcp/127.0.0.1:7447', got none"
        raise ValueError(msg)
    if lease_ms is not None and lease_ms <= 0:
        msg = f"lease_ms: expected a positive number of ms, got {lease_ms}"
        raise ValueError(msg)
    return SessionSettings(connect=tuple(connect), listen=tuple(listen), config_file=config_file,
                           mode="router", multicast=False, lease_ms=lease_ms)  # fmt: skip


def router_config(settings: SessionSettings, *,
                  block_timeout_ms: int = DEFAULT_BLOCK_TIMEOUT_MS) -> object:  # fmt: skip
    """The ``zenoh.Config`` of a router: ``settings`` plus the send-queue wait (see
    DEFAULT_BLOCK_TIMEOUT_MS).

    Raises:
        ValueError: if ``block_timeout_ms`` is not positive.
    """
    if block_timeout_ms <= 0:
        msg = f"block_timeout_ms: expected a positive number of ms, got {block_timeout_ms}"
        raise ValueError(msg)
    conf: Any = zenoh_config(settings)
    wait_us = block_timeout_ms * 1000
    conf.insert_json5("transport/link/tx/queue/congestion_control/block/wait_before_close",
                      json.dumps(wait_us))  # fmt: skip
    return conf


class Router:
    """Logs the sessions of an open router session joining and leaving (Zenoh's threads).

    Attributes:
        joined, left: transports opened and closed since start.
    """

    def __init__(self, session: Any) -> None:
        self.joined = 0
        self.left = 0
        self._lock = threading.Lock()
        self._since: dict[str, float] = {}
        info = session.info
        self._listeners = [
            info.declare_transport_events_listener(self._on_transport, history=True),
            info.declare_link_events_listener(self._on_link, history=True),
        ]

    @property
    def connected(self) -> int:
        """Sessions connected right now."""
        with self._lock:
            return len(self._since)

    def _on_transport(self, event: Any) -> None:
        import zenoh

        t = event.transport
        zid, kind = str(t.zid), str(t.whatami).rsplit(".", 1)[-1].lower()
        now = time.monotonic()
        with self._lock:
            if event.kind == zenoh.SampleKind.PUT:
                self.joined += 1
                self._since[zid] = now
                n = len(self._since)
                log.info("session joined: %s %s (%d connected)", kind, zid, n)
                return
            since = self._since.pop(zid, None)
            if since is None:  # Zenoh may report one close twice
                return
            self.left += 1
            n = len(self._since)
        log.info("session left: %s %s after %.1f s (%d connected)", kind, zid, now - since, n)

    def _on_link(self, event: Any) -> None:
        import zenoh

        link = event.link
        verb = "up" if event.kind == zenoh.SampleKind.PUT else "down"
        log.info("link %s: %s -> %s (%s)", verb, link.dst, link.src, link.zid)  # remote -> here

    def close(self) -> None:
        """Stop listening for events (before the session closes)."""
        for listener in self._listeners:
            listener.undeclare()


def run(settings: SessionSettings, stop: threading.Event, *,
        block_timeout_ms: int = DEFAULT_BLOCK_TIMEOUT_MS) -> int:  # fmt: skip
    """Route until ``stop`` is set; returns the exit code (0; 2 if the session cannot open, e.g.
    a port in use)."""
    conf: Any = router_config(settings, block_timeout_ms=block_timeout_ms)
    try:
        session = open_session(conf)
    except ConfigError as e:
        log.error("%s", e)
        return 2
    with session:
        router = Router(session)
        log.info("%s: %s listening on %s (multicast off, lease %s ms, send-queue wait %d ms)",
                 READY_MESSAGE, session.info.zid(), ", ".join(settings.listen), settings.lease_ms,
                 block_timeout_ms)  # fmt: skip
        stop.wait()
        router.close()
        log.info("router stopping: %d sessions joined, %d left, %d still connected",
                 router.joined, router.left, router.connected)  # fmt: skip
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The router's flags (``python -m hil.router``; and ``hil router`` once it is wired in)."""
    p.add_argument("-l", "--listen", action="append", default=[], metavar="ENDPOINT",
                   type=cli.endpoint,
                   help=f"endpoint to listen on, e.g. tcp/192.168.2.1:7447 (repeatable; default "
                   f"{DEFAULT_ROUTER_LISTEN}, loopback only)")  # fmt: skip
    p.add_argument("-e", "--connect", action="append", default=[], metavar="ENDPOINT",
                   type=cli.endpoint,
                   help="another router to connect to (repeatable; default none)")  # fmt: skip
    p.add_argument("--zenoh-config", type=cli.nonempty, metavar="FILE.json5",
                   help="Zenoh JSON5 config file applied first; the flags override it")  # fmt: skip
    p.add_argument("--lease-ms", type=cli.lease_ms, default=DEFAULT_LEASE_MS, metavar="MS",
                   help=f"transport lease: a silent session is dropped after this long "
                   f"(default {DEFAULT_LEASE_MS}; Zenoh's own is 10000)")  # fmt: skip
    p.add_argument("--block-timeout-ms", type=cli.integer(1, 60_000, what="a time in ms"),
                   default=DEFAULT_BLOCK_TIMEOUT_MS, metavar="MS",
                   help=f"drop a session whose send queue stayed full this long, so a dead link "
                   f"does not stall the others (default {DEFAULT_BLOCK_TIMEOUT_MS}; Zenoh's own is "
                   f"5000)")  # fmt: skip


def build_parser(prog: str = "python -m hil.router") -> argparse.ArgumentParser:
    """The router's argument parser."""
    p = cli.ArgumentParser(prog=prog, description=DESCRIPTION)
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    add_arguments(p)
    return p


def run_args(args: argparse.Namespace) -> int:
    """Route as the parsed flags say (logging already set up); bad flags exit 2."""
    from runtime.cli import stop_on_signals

    try:
        listen = args.listen or (DEFAULT_ROUTER_LISTEN,)
        settings = router_settings(listen, connect=args.connect, config_file=args.zenoh_config,
                                   lease_ms=args.lease_ms)  # fmt: skip
        router_config(settings, block_timeout_ms=args.block_timeout_ms)  # bad file: exit 2
    except (ValueError, FileNotFoundError) as e:
        print(f"router: {e}", file=sys.stderr, flush=True)
        return 2
    return run(settings, stop_on_signals(), block_timeout_ms=args.block_timeout_ms)


def router_command(listen: Sequence[str], *, connect: Sequence[str] = (),
                   extra: Sequence[str] = ()) -> list[str]:  # fmt: skip
    """Command line that starts a router process (for launchers and tests)."""
    cmd = [sys.executable, "-m", "hil.router"]
    for e in listen:
        cmd += ["--listen", e]
    for e in connect:
        cmd += ["--connect", e]
    return [*cmd, *extra]


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m hil.router``."""
    from runtime.cli import setup_logging

    args = build_parser().parse_args(argv)
    setup_logging("router", args.verbose)
    return run_args(args)


if __name__ == "__main__":
    sys.exit(main())
