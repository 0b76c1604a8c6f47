"""Zenoh session set-up shared by every process: one set of flags, one config builder.

Defaults keep a run private to this machine: peer mode, multicast scouting off, loopback
endpoints only. ``--connect``/``--listen`` and a JSON5 config file open it up to routers and
other hosts (in that order of precedence: file, then flags).
"""

from __future__ import annotations

import argparse
import json
import socket
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "DEFAULT_LEASE_MS",
    "DEFAULT_LISTEN",
    "SessionSettings",
    "add_zenoh_arguments",
    "free_tcp_port",
    "settings_from_args",
    "zenoh_config",
]

DEFAULT_LEASE_MS = 1000
"""Transport lease: a hung peer is detected in about 1 s (Zenoh's own default is 10 s)."""

DEFAULT_LISTEN = "tcp/127.0.0.1:0"
"""A loopback listener on a port the OS chooses; gossip tells the other peers where it is."""


@dataclass(frozen=True, slots=True)
class SessionSettings:
    """How one process joins the Zenoh network.

    Attributes:
        connect: endpoints to connect to (e.g. ``tcp/127.0.0.1:7447``).
        listen: endpoints to listen on; loopback only unless configured.
        config_file: optional JSON5 Zenoh config applied first; the fields above override it.
        mode: ``peer`` (default) or ``client``.
        multicast: multicast scouting; off by default so runs never cross-connect.
        lease_ms: transport lease in ms: a hung peer (stopped, frozen, cable pulled) is declared
            gone, and its liveliness tokens with it, after this long. Zenoh's default is 10 s;
            ours is 1 s, with keep-alives every lease / 4.
    """

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = (DEFAULT_LISTEN,)
    config_file: str | None = None
    mode: str = "peer"
    multicast: bool = False
    lease_ms: int | None = DEFAULT_LEASE_MS


def zenoh_config(settings: SessionSettings) -> object:
    """Build a ``zenoh.Config`` from ``settings`` (zenoh is imported here, not at module import)."""
    import zenoh

    if settings.config_file:
        path = Path(settings.config_file)
        if not path.is_file():
            msg = f"zenoh config file not found: {path}"
            raise FileNotFoundError(msg)
        conf = zenoh.Config.from_file(str(path))
    else:
        conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(settings.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast))
    if settings.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    if settings.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
    if settings.lease_ms is not None:
        conf.insert_json5("transport/link/tx/lease", json.dumps(settings.lease_ms))
    return conf


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the shared Zenoh flags (--connect, --listen, --zenoh-config, --zenoh-mode, --multicast, --lease-ms)."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("-e", "--connect", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to connect to, e.g. tcp/192.168.2.1:7447 (repeatable)")  # fmt: skip
    g.add_argument("-l", "--listen", action="append", default=[], metavar="ENDPOINT",
                   help=f"endpoint to listen on (repeatable; default {DEFAULT_LISTEN}, loopback only)")  # fmt: skip
    g.add_argument("--zenoh-config", metavar="FILE.json5",
                   help="Zenoh JSON5 config file; --connect/--listen override its endpoints")  # fmt: skip
    g.add_argument("--zenoh-mode", choices=("peer", "client"), default="peer",
                   help="Zenoh session mode (default: peer)")  # fmt: skip
    g.add_argument("--multicast", action="store_true",
                   help="enable multicast scouting (off by default so runs never cross-connect)")  # fmt: skip
    g.add_argument("--lease-ms", type=int, default=DEFAULT_LEASE_MS, metavar="MS",
                   help=f"transport lease: a hung peer is declared gone after this long (default {DEFAULT_LEASE_MS}; Zenoh's own is 10000)")  # fmt: skip


def settings_from_args(args: argparse.Namespace) -> SessionSettings:
    """The SessionSettings that the flags of :func:`add_zenoh_arguments` describe."""
    listen: Sequence[str] = args.listen or ((DEFAULT_LISTEN,) if args.zenoh_mode == "peer" else ())
    return SessionSettings(
        connect=tuple(args.connect), listen=tuple(listen), config_file=args.zenoh_config,
        mode=args.zenoh_mode, multicast=args.multicast, lease_ms=args.lease_ms,
    )  # fmt: skip


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now (for tests and the launcher)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
