"""runtime.session.linger and unsent_tcp_bytes on real loopback sockets (what Zenoh's are)."""

from __future__ import annotations

import contextlib
import socket
import sys
import threading

import pytest

from runtime.session import linger, unsent_tcp_bytes

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="SIOCOUTQ via /proc is Linux's")


def _pair() -> tuple[socket.socket, socket.socket, socket.socket]:
    srv = socket.create_server(("127.0.0.1", 0))
    tx = socket.create_connection(srv.getsockname())
    rx, _ = srv.accept()
    return srv, tx, rx


def test_a_reader_that_has_not_read_holds_the_linger_until_it_does() -> None:
    srv, tx, rx = _pair()
    try:
        # small buffers: a few KB fill them at once, and the reader takes them in a moment
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        tx.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 8192)
        tx.setblocking(False)
        sent = 0
        with contextlib.suppress(BlockingIOError):  # fill the buffers until a send would block
            while True:
                sent += tx.send(bytes(4096))
        unsent = unsent_tcp_bytes()
        assert unsent is not None and unsent > 0
        assert linger(0.1, grace_s=0.0) is False  # nobody read: not drained in time
        got = 0

        def read() -> None:
            nonlocal got
            while got < sent:
                got += len(rx.recv(1 << 20))

        reader = threading.Thread(target=read)
        reader.start()
        assert linger(10.0, grace_s=0.0) is True
        reader.join(10)
        assert got == sent and unsent_tcp_bytes() == 0
    finally:
        for s in (tx, rx, srv):
            s.close()


def test_a_stop_ends_the_linger_at_once() -> None:
    srv, tx, rx = _pair()
    try:
        stop = threading.Event()
        stop.set()
        assert linger(10.0, stop=stop) is False  # queues empty, but the grace is cut short
    finally:
        for s in (tx, rx, srv):
            s.close()
