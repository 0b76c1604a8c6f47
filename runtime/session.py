"""Zenoh session set-up shared by every process: one set of flags, one config builder.

Defaults keep a run private to this machine: peer mode, multicast scouting off, loopback
endpoints only. ``--connect``/``--listen`` and a JSON5 config file open it up to routers and
other hosts (in that order of precedence: file, then flags).

``--secure DIR`` adds the secure profile of :mod:`runtime.security` on top of all of that:
TLS links only (a ``tcp/`` endpoint is refused), mutual TLS with the CA and this process's own
certificate in DIR, and Zenoh access control by certificate name. Each program names its
identity (the certificate it presents) with ``add_zenoh_arguments(parser, identity=...)``;
``--identity NAME`` overrides it.
"""

from __future__ import annotations

import argparse
import functools
import json
import logging
import os
import re
import socket
import struct
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, overload

from interfaces.errors import ConfigError
from runtime.security import (
    IDENTITIES,
    SecureSettings,
    check_cert_files,
    check_tls_endpoints,
    secure_profile,
)

if TYPE_CHECKING:
    import zenoh

__all__ = [
    "DEFAULT_LEASE_MS",
    "DEFAULT_LISTEN",
    "DEFAULT_SECURE_LISTEN",
    "SOCKET_BUFFER_BYTES",
    "SecureSettings",
    "SessionSettings",
    "add_zenoh_arguments",
    "declare_publishers",
    "free_tcp_port",
    "linger",
    "open_session",
    "settings_from_args",
    "unmatched",
    "unsent_tcp_bytes",
    "wait_for_subscribers",
    "zenoh_config",
    "zenoh_reason",
]

DEFAULT_LEASE_MS = 1000
"""Transport lease: a hung peer is detected in about 1 s (Zenoh's own default is 10 s)."""
BLOCK_WAIT_US = 50_000
"""Longest a put with congestion control BLOCK waits for room in one link's transmit queue before
Zenoh closes that link (Zenoh's own default is 5 s). A peer that stops reading (a stopped or hung
recorder) holds the loop's puts back for at most this long instead of up to the lease; a healthy
peer never lets the queue and its socket buffers fill, so it loses nothing."""

SOCKET_BUFFER_BYTES = 1 << 20
"""Send and receive buffer of every TCP/TLS link (unless a --zenoh-config file says otherwise).
A peer that stops reading (a SIGSTOPped recorder) must be dropped by the lease before the
publishers' puts block on it. With Linux's loopback defaults (16 KB to send, a 128 KB receive
buffer) a stopped recorder's links filled in about 0.6 s at 100 Hz, before the 1 s lease, and
the realtime loop lost up to 17 periods; 1 MiB each lasts over 10 s at 100 Hz and 2 s at 500 Hz.
Linux caps the value at net.core.wmem_max and rmem_max (4 MiB here; 208 KiB on many systems,
which halves the figures). A fixed size also turns off the kernel's autotuning of these links,
which the contract's rates never need."""

CONNECT_RETRY = {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}
"""How often a lost link is redialled (unless a --zenoh-config file says otherwise)."""

DEFAULT_LISTEN = "tcp/127.0.0.1:0"
"""A loopback listener on a port the OS chooses; gossip tells the other peers where it is."""

DEFAULT_SECURE_LISTEN = "tls/127.0.0.1:0"
"""The same with ``--secure``: a loopback TLS listener."""

log = logging.getLogger("runtime.session")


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
        secure: the secure profile (mutual TLS + access control); None: plain links.
        block_wait_us: how long a blocking put may wait on a full link queue before Zenoh
            closes that link, us (``BLOCK_WAIT_US``); None: Zenoh's or the config file's.
    """

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = (DEFAULT_LISTEN,)
    config_file: str | None = None
    mode: str | None = "peer"
    multicast: bool | None = False
    lease_ms: int | None = DEFAULT_LEASE_MS
    block_wait_us: int | None = BLOCK_WAIT_US
    secure: SecureSettings | None = None


def zenoh_config(settings: SessionSettings) -> zenoh.Config:
    """Build a ``zenoh.Config`` from ``settings`` (zenoh is imported here, not at module import).

    With ``settings.secure`` the secure profile goes on last (over a config file's TLS and access
    control sections), every endpoint of the result must be ``tls/``, and the certificate files
    are checked; Zenoh's TLS warnings (a refused handshake) are then logged to stdout.

    Raises:
        ConfigError: the config file is missing or not a valid Zenoh config, Zenoh refuses an
            endpoint; with ``secure``: a non-TLS endpoint, or a certificate file that is missing,
            unreadable or not PEM (the message names it).
    """
    import zenoh

    if settings.config_file:
        path = Path(settings.config_file)
        if not path.is_file():
            problem = "expected a file, got a directory" if path.is_dir() else "not found"
            msg = f"--zenoh-config {path}: {problem}"
            raise ConfigError(msg)
        try:
            conf = zenoh.Config.from_file(str(path))
        except zenoh.ZError as e:
            msg = f"--zenoh-config {path}: not a valid Zenoh config: {zenoh_reason(e)}"
            raise ConfigError(msg) from None
    else:
        conf = zenoh.Config()
        # Reconnect fast after a link comes back (Zenoh's default waits 1 s, doubling to 4 s):
        # thrust returns within ~0.1 s of a cable being plugged back in instead of seconds.
        conf.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
        # Every payload of the contract is below Zenoh's shared-memory threshold (3 KB), so
        # shared memory never carries one; but a transport that negotiates it stalled both
        # services for 50-110 ms when a peer (a recorder) joined a running realtime loop.
        conf.insert_json5("transport/shared_memory/enabled", "false")
        for link in ("tcp", "tls"):
            for option in ("so_sndbuf", "so_rcvbuf"):
                conf.insert_json5(f"transport/link/{link}/{option}", str(SOCKET_BUFFER_BYTES))
    # None: keep what the config file says (flags override a file only when given)
    if settings.mode is not None:
        conf.insert_json5("mode", json.dumps(settings.mode))
    if settings.multicast is not None:
        conf.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast))
    try:
        if settings.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
        if settings.listen or not settings.config_file:
            # Always explicit: with none given Zenoh's peer default is tcp/[::]:0, every interface.
            conf.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
    except zenoh.ZError as e:
        msg = (f"--connect {', '.join(settings.connect) or '(none)'}, --listen "
               f"{', '.join(settings.listen) or '(none)'}: {zenoh_reason(e)}")  # fmt: skip
        raise ConfigError(msg) from None
    if settings.lease_ms is not None:
        conf.insert_json5("transport/link/tx/lease", json.dumps(settings.lease_ms))
    if settings.block_wait_us is not None:
        conf.insert_json5("transport/link/tx/queue/congestion_control/block/wait_before_close",
                          json.dumps(settings.block_wait_us))  # fmt: skip
    if settings.secure is not None:
        _apply_secure(conf, settings.secure)
    _init_zenoh_log()
    return conf


def zenoh_reason(e: Exception) -> str:
    """A Zenoh error on one line, without the Rust source locations it carries."""
    text = " ".join(line.strip() for line in str(e).splitlines() if line.strip())
    return _RUST_LOCATION.sub("", text)


_RUST_LOCATION: Final = re.compile(r" at /\S+\.rs:\d+\.?")


@overload
def open_session(conf: zenoh.Config) -> zenoh.Session: ...
@overload
def open_session(conf: zenoh.Config, *, until: threading.Event) -> zenoh.Session | None: ...
def open_session(conf: zenoh.Config, *, until: threading.Event | None = None
                 ) -> zenoh.Session | None:  # fmt: skip
    """``zenoh.open(conf)``; ConfigError saying why if Zenoh cannot open it (an endpoint it cannot
    listen on, such as a port in use, or a config it refuses).

    Given ``until``, a client whose router does not answer yet (not started, or the link cut at
    that moment) keeps trying every ``ROUTER_RETRY_S`` and says so in the log, as a peer does on
    its own; ``None`` if ``until`` is set first. Without it, that is a ConfigError at once.
    """
    import zenoh

    started = time.monotonic()
    tries = 0
    while True:
        try:
            session = zenoh.open(conf)
        except zenoh.ZError as e:
            reason = zenoh_reason(e)
            unreachable = reason.startswith("Unable to connect")
            if until is None or not unreachable:
                if unreachable:
                    connect = json.loads(conf.get_json("connect/endpoints"))
                    msg = f"no router answers at {connect}: {reason}"
                    raise ConfigError(msg) from None
                endpoints = json.loads(conf.get_json("listen/endpoints"))
                msg = f"cannot open the Zenoh session (listening on {endpoints}): {reason}"
                raise ConfigError(msg) from None
            if tries % ROUTER_RETRY_LOG_EVERY == 0:
                log.warning("no router answers yet (%s); retrying every %g s until one does",
                            reason, ROUTER_RETRY_S)  # fmt: skip
            tries += 1
            if until.wait(ROUTER_RETRY_S):
                return None
            continue
        if tries:
            log.info("router answered after %.1f s", time.monotonic() - started)
        return session


ROUTER_RETRY_S: Final = 0.2
ROUTER_RETRY_LOG_EVERY: Final = 50  # one line each 10 s while it waits


def _apply_secure(conf: zenoh.Config, secure: SecureSettings) -> None:
    mode = json.loads(conf.get_json("mode"))
    for what in ("connect", "listen"):
        endpoints = json.loads(conf.get_json(f"{what}/endpoints"))
        if isinstance(endpoints, dict):  # Zenoh's per-mode form {"peer": [...], "router": [...]}
            endpoints = endpoints.get(mode) or []
        check_tls_endpoints(endpoints, what)
    check_cert_files(secure)
    for path, value in secure_profile(secure, mode).items():
        conf.insert_json5(path, json.dumps(value))
    log.info(
        "secure: mutual TLS as %r (%s, CA %s); access control on %s, default deny",
        secure.identity,
        secure.cert_path,
        secure.ca_path,
        secure.namespace or "any namespace",
    )


@functools.cache
def _init_zenoh_log() -> None:
    """Once per process: Zenoh's own log (stdout) at error level, TLS link warnings included, so a
    refused handshake (unknown CA, plain TCP on a TLS port) shows in the process's log.
    ``RUST_LOG`` (Zenoh's own variable, e.g. ``RUST_LOG=zenoh=debug``) overrides the level."""
    import zenoh

    if not sys.stdout.isatty():
        os.environ.setdefault("NO_COLOR", "1")  # no ANSI colour codes in log files
    try:
        zenoh.init_log_from_env_or("error,zenoh_link_tls=warn")
    except Exception as e:  # a logger set up already by the embedding program: keep it
        log.debug("zenoh logging not initialised: %s", e)


def add_zenoh_arguments(parser: argparse.ArgumentParser, *, identity: str | None = None) -> None:
    """Add the shared Zenoh flags (--connect, --listen, --zenoh-config, --zenoh-mode, --multicast,
    --lease-ms, --secure, --identity).

    Args:
        parser: the program's parser.
        identity: the certificate this program presents with ``--secure`` (its role, e.g.
            ``"controller"``); None: the user must give ``--identity``.
    """
    from runtime import cli

    g = parser.add_argument_group("zenoh")
    g.add_argument(
        "-e",
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        type=cli.endpoint,
        help="endpoint to connect to, e.g. tcp/192.168.2.1:7447 (repeatable)",
    )
    g.add_argument(
        "-l",
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        type=cli.endpoint,
        help=f"endpoint to listen on (repeatable; default {DEFAULT_LISTEN}, loopback only)",
    )
    g.add_argument(
        "--zenoh-config",
        type=cli.nonempty,
        metavar="FILE.json5",
        help="Zenoh JSON5 config file; --connect/--listen override its endpoints",
    )
    g.add_argument(
        "--zenoh-mode",
        choices=("peer", "client"),
        default=None,
        help="Zenoh session mode (default: peer, or the --zenoh-config file's)",
    )
    g.add_argument(
        "--multicast",
        action="store_true",
        help="enable multicast scouting (off by default so runs never cross-connect)",
    )
    g.add_argument(
        "--lease-ms",
        type=cli.lease_ms,
        default=None,
        metavar="MS",
        help="transport lease: a hung peer is declared gone after this long "
        f"(default {DEFAULT_LEASE_MS}, or the --zenoh-config file's; "
        "Zenoh's own is 10000)",
    )
    g.add_argument(
        "--secure",
        type=cli.nonempty,
        metavar="DIR",
        help="mutual TLS and access control with the certificates in DIR (ca.pem, "
        "IDENTITY.pem, IDENTITY-key.pem; test ones: scripts/make-test-certs.sh DIR); "
        f"tls/ endpoints only, default listen {DEFAULT_SECURE_LISTEN}",
    )
    g.add_argument(
        "--identity",
        default=identity,
        metavar="NAME",
        help="with --secure: the certificate DIR/NAME.pem to present, one of "
        f"{', '.join(IDENTITIES)} (default: {identity or 'none, give it'})",
    )


def settings_from_args(args: argparse.Namespace) -> SessionSettings:
    """The SessionSettings that the flags of :func:`add_zenoh_arguments` describe.

    With ``--secure`` the access-control policy is for ``args.namespace`` (if the program has
    such a flag and it is set; otherwise for any namespace).

    Raises:
        ConfigError: ``--secure`` without an identity, or with a non-TLS endpoint.
    """
    secure = _secure_from_args(args)
    default = DEFAULT_LISTEN if secure is None else DEFAULT_SECURE_LISTEN
    from_file = args.zenoh_config is not None
    # A flag overrides the config file only when given; without a file the defaults apply.
    mode = args.zenoh_mode or (None if from_file else "peer")
    multicast = True if args.multicast else (None if from_file else False)
    lease = (args.lease_ms if args.lease_ms is not None
             else (None if from_file else DEFAULT_LEASE_MS))  # fmt: skip
    listen: Sequence[str] = args.listen or ((default,) if mode == "peer" else ())
    if secure is not None:
        check_tls_endpoints(args.connect, "--connect")
        check_tls_endpoints(listen, "--listen")
    return SessionSettings(
        connect=tuple(args.connect), listen=tuple(listen), config_file=args.zenoh_config,
        mode=mode, multicast=multicast, lease_ms=lease, secure=secure,
        block_wait_us=None if from_file else BLOCK_WAIT_US,
    )  # fmt: skip


def _secure_from_args(args: argparse.Namespace) -> SecureSettings | None:
    cert_dir = getattr(args, "secure", None)
    if cert_dir is None:
        return None
    identity = getattr(args, "identity", None)
    if not identity:
        msg = (f"--secure {cert_dir}: name the certificate this process presents with "
               f"--identity NAME (one of {', '.join(IDENTITIES)})")  # fmt: skip
        raise ConfigError(msg)
    ns = getattr(args, "namespace", None)
    return SecureSettings(
        cert_dir=cert_dir, identity=identity, namespace=ns if isinstance(ns, str) else None
    )


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now (for tests and the launcher)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def declare_publishers(session: Any, keys: Sequence[str]) -> dict[str, Any]:
    """One reliable, congestion-control BLOCK publisher per key (in the order given)."""
    import zenoh

    return {
        key: session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
        )
        for key in dict.fromkeys(keys)
    }


def unmatched(pubs: dict[str, Any]) -> list[str]:
    """The keys whose publisher has no matching subscriber now."""
    return [k for k, p in pubs.items() if not p.matching_status.matching]


def wait_for_subscribers(
    pubs: dict[str, Any], timeout_s: float, stop: threading.Event | None = None
) -> list[str]:
    """Wait until every publisher has a matching subscriber, at most ``timeout_s`` (wall s).

    Returns the keys still without a subscriber (empty when all matched). Zenoh's matching
    listeners wake the wait; it also looks at ``stop`` every 0.1 s.
    """
    stop = stop or threading.Event()
    if not unmatched(pubs):
        return []
    changed = threading.Event()
    listeners: list[Any] = []
    deadline = time.monotonic() + max(timeout_s, 0.0)
    try:
        for p in pubs.values():  # one by one: a failed declaration leaves none behind
            listeners.append(p.declare_matching_listener(lambda _status: changed.set()))
        while True:
            changed.clear()
            missing = unmatched(pubs)
            left = deadline - time.monotonic()
            if not missing or left <= 0 or stop.is_set():
                return missing
            changed.wait(min(left, 0.1))  # short slices: Ctrl-C (stop) ends the wait promptly
    finally:
        for listener in listeners:
            listener.undeclare()


LINGER_CHECK_S = 0.01
"""How often :func:`linger` reads the send queues, s."""
LINGER_GRACE_S = 0.5
"""After the send queues are empty, how long a session stays open for the receivers to read what
their own socket buffers hold."""


_INET = (socket.AF_INET, socket.AF_INET6)


def unsent_tcp_bytes() -> int | None:
    """Bytes this process's TCP sockets still hold unsent or unacknowledged (Linux ``SIOCOUTQ``).

    Zenoh's own sockets are among them: Zenoh has no flush, so this is how a program that just
    published tells whether its data has left. Each socket is read through a duplicate of its
    descriptor, so Zenoh's own is never touched. None where this is not Linux.
    """
    try:
        import fcntl
        import termios

        names = os.listdir("/proc/self/fd")
    except (ImportError, OSError):
        return None
    total = 0
    for name in names:
        try:
            if not os.readlink(f"/proc/self/fd/{name}").startswith("socket:"):
                continue
            dup = os.dup(int(name))  # fails (EBADF) if Zenoh closed it meanwhile
        except OSError:
            continue
        try:
            with socket.socket(fileno=dup) as sock:  # closes the duplicate only
                if sock.type == socket.SOCK_STREAM and sock.family in _INET:
                    # TIOCOUTQ is SIOCOUTQ for a socket: bytes in the send queue
                    total += struct.unpack("i", fcntl.ioctl(dup, termios.TIOCOUTQ, bytes(4)))[0]
        except OSError:
            continue
    return total


def linger(
    timeout_s: float, *, grace_s: float = LINGER_GRACE_S, stop: threading.Event | None = None
) -> bool:
    """Keep a session that just published open until its data has been taken; call before close.

    Closing a Zenoh session gives each queued batch only a keep-alive period to go out and resets
    a connection whose peer is still behind, so a subscriber more than about 0.25 s behind loses
    the tail of what was put. This waits until every TCP send queue of the process is empty in
    three checks 10 ms apart (at most ``timeout_s``), then ``grace_s`` more for the receivers to
    read their socket buffers. Limit: an empty send queue means the receiver's kernel has the
    data, not its program; one that needs longer than ``grace_s`` to read its buffer (up to
    SOCKET_BUFFER_BYTES) may still miss the end. Returns False when the queues were not empty
    in time or ``stop`` was set.
    """
    stop = stop or threading.Event()
    deadline = time.monotonic() + max(timeout_s, 0.0)
    empty = 0
    while True:
        unsent = unsent_tcp_bytes()
        if unsent is None:  # not Linux: the grace alone
            break
        empty = empty + 1 if unsent == 0 else 0
        if empty >= 3:
            break
        if time.monotonic() >= deadline or stop.wait(LINGER_CHECK_S):
            return False
    return not stop.wait(min(grace_s, max(deadline - time.monotonic(), 0.0)))
