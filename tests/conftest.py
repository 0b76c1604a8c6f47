"""Fixtures for tests that start real processes talking Zenoh on loopback.

Each test gets its own free port and namespace, multicast scouting stays off, and the test's
own session is the rendezvous the services connect to. Waits are on events (liveliness, messages,
process exit) with generous timeouts, never fixed sleeps.
"""

from __future__ import annotations

import signal
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from support import Alive, Inbox, Net, Service

from interfaces.keys import Keys
from runtime.session import SessionSettings, free_tcp_port, zenoh_config


@pytest.fixture(scope="session", autouse=True)
def _compiled_kernels() -> None:
    """Compile the numba kernels once, before any test starts a service that needs them (on a
    fresh clone each service would otherwise compile them itself while a test waits)."""
    from hil.run import warm_kernels

    warm_kernels()


@pytest.fixture(autouse=True)
def _own_signal_handlers() -> Iterator[None]:
    """Each test starts with Python's own SIGINT handler (KeyboardInterrupt) and leaves the
    handlers as it found them. A suite started in the background by a non-interactive shell
    inherits SIGINT ignored, and Python then installs no handler: a test that sends itself a
    Ctrl-C got nothing. A command run in process (``main(argv)``) may install its own too."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    for s, handler in saved.items():
        if handler is not None:  # None: set from C, not restorable from Python
            signal.signal(s, handler)


@pytest.fixture
def net() -> Net:
    return Net(port=free_tcp_port(), keys=Keys(f"test/t{uuid.uuid4().hex[:10]}"))


@pytest.fixture
def spawn(tmp_path: Path) -> Iterator[Callable[..., Service]]:
    started: list[Service] = []

    def start(module: str, *args: str) -> Service:
        s = Service(module, list(args), tmp_path / f"{module}-{len(started)}.log")
        started.append(s)
        return s

    yield start
    for s in started:
        s.close()


@pytest.fixture
def session(net: Net) -> Iterator[Any]:
    """The test's own Zenoh session, listening on the rendezvous port."""
    import zenoh

    with zenoh.open(zenoh_config(SessionSettings(listen=(net.endpoint,)))) as s:
        yield s


@pytest.fixture
def alive(session: Any, net: Net) -> Alive:
    a = Alive()
    a._sub = session.liveliness().declare_subscriber(net.keys.alive_any, a, history=True)  # type: ignore[attr-defined]
    return a


@pytest.fixture
def inbox(session: Any) -> Iterator[Callable[[str, Callable[[bytes], Any]], Inbox]]:
    """inbox(key, decode): an Inbox subscribed to ``key`` on the test's session."""
    subs: list[Any] = []

    def make(key: str, decode: Callable[[bytes], Any]) -> Inbox:
        box = Inbox(decode)
        subs.append(session.declare_subscriber(key, box))
        return box

    yield make
    for s in subs:
        s.undeclare()
