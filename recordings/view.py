"""``hil view``: a running namespace, live in the Foxglove app, over Foxglove's WebSocket protocol.

``python -m recordings.view`` (or ``hil view``, or ``hil run --foxglove [PORT]``) subscribes to
``{ns}/**`` and serves what arrives with the foxglove-sdk server (``ws://127.0.0.1:8765`` by
default; in the app: Open connection, Foxglove WebSocket) with the recordings' channels: one per
key, CDR with the same ``ros2msg`` schemas and topics (:mod:`recordings.channels`; a key of
unknown type as dp_hil_msgs/msg/RawSample), and ``/tf`` and ``/tf_static`` derived from the states
(:mod:`recordings.tf`), so ``recordings/foxglove/dp-hil-layout.json`` works live too. Log times
are the receive times (wall clock).

A viewer never slows the loop: the Zenoh callback only appends the sample to a bounded queue
(the oldest is dropped when it is full, and counted); one thread hands the samples to the
server, which keeps a bounded backlog per client and drops for a client that does not read.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from typing import Any, Final

import foxglove
from foxglove.websocket import ServerListener

from interfaces.errors import EncodingError
from interfaces.keys import DEFAULT_NAMESPACE, Keys
from interfaces.messages import VehicleState
from recordings.channels import (
    CDR,
    ROS2MSG,
    channel_spec,
    encode_raw_sample,
    message_types,
)
from recordings.tf import (
    TF_MESSAGE_SCHEMA,
    TF_MESSAGE_TYPE,
    encode_tf_message,
    static_transforms,
    tf_from_odometry,
)
from runtime import cli

__all__ = ["DEFAULT_PORT", "Viewer", "add_arguments", "main", "run_args", "view_command"]

log = logging.getLogger("view")

DEFAULT_PORT: Final = 8765
"""Foxglove's usual WebSocket port."""
QUEUE_LIMIT: Final = 100_000
"""Samples held for the sender thread (about 30 s of a 1 kHz loop); beyond, the oldest go."""
TF_STATIC_TOPIC: Final = "/tf_static"
BACKLOG: Final = 1024
"""Messages the server holds per client that does not read; beyond, it drops for that client."""


class Viewer:
    """Serves the samples handed to :meth:`on_sample` to Foxglove clients."""

    def __init__(self, keys: Keys, *, host: str = "127.0.0.1", port: int = DEFAULT_PORT) -> None:
        self.keys = keys
        self._fox = foxglove
        self._ctx = foxglove.Context()
        viewer = self

        class Listener(ServerListener):
            def on_subscribe(self, client: Any, channel: Any) -> None:
                if channel.topic == TF_STATIC_TOPIC:  # latched: each new subscriber gets it
                    viewer._static_wanted = True
                    viewer._wake.set()

        self._static: tuple[int, bytes] | None = None
        self._static_wanted = False
        self.server = foxglove.start_server(name=f"dp-hil {keys.namespace}", host=host,
                                            port=port, context=self._ctx,
                                            server_listener=Listener(),
                                            message_backlog_size=BACKLOG)  # fmt: skip
        self._types = message_types(keys)
        self._channels: dict[str, Any] = {}
        self._queue: deque[tuple[int, str, bytes]] = deque(maxlen=QUEUE_LIMIT)
        self.received = 0
        self.sent = 0
        self.most_queued = 0
        """The longest the queue got: short while the sender keeps up (no client holds it)."""
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread = threading.Thread(target=self._run, name="foxglove-sender", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self.server.port)

    @property
    def dropped(self) -> int:
        return self.received - self.sent - len(self._queue)

    def on_sample(self, sample: Any) -> None:
        """Zenoh's callback: queue the sample, never block."""
        self._queue.append((time.time_ns(), str(sample.key_expr), sample.payload.to_bytes()))
        self.received += 1
        self.most_queued = max(self.most_queued, len(self._queue))
        self._wake.set()

    def _channel(self, topic: str, name: str, text: str) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            schema = self._fox.Schema(name=name, encoding=ROS2MSG, data=text.encode())
            ch = self._fox.Channel(topic, schema=schema, message_encoding=CDR, context=self._ctx)
            self._channels[topic] = ch
        return ch

    def _send(self, recv_ns: int, key: str, data: bytes) -> None:
        spec = channel_spec(key, self._types)
        payload = data if spec.stamped else encode_raw_sample(key, data)
        self._channel(spec.topic, spec.schema_name, spec.schema_text).log(payload, log_time=recv_ns)
        if key == self.keys.state:
            self._send_tf(recv_ns, data)

    def _send_tf(self, recv_ns: int, data: bytes) -> None:
        tf = tf_from_odometry(data)
        if tf is None:
            return
        if self._static is None:
            try:
                st = VehicleState.from_bytes(data)
            except EncodingError:
                return
            self._static = (recv_ns, encode_tf_message(static_transforms(
                st.stamp_ns, world_frame=st.frame_id, body_frame=st.child_frame_id)))  # fmt: skip
            self._send_static()
        self._channel("/tf", TF_MESSAGE_TYPE, TF_MESSAGE_SCHEMA).log(tf[1], log_time=recv_ns)

    def _send_static(self) -> None:
        self._static_wanted = False
        if self._static is not None:
            ch = self._channel(TF_STATIC_TOPIC, TF_MESSAGE_TYPE, TF_MESSAGE_SCHEMA)
            ch.log(self._static[1], log_time=self._static[0])

    def _run(self) -> None:
        q = self._queue
        while not self._stop.is_set():
            self._wake.wait(0.1)
            self._wake.clear()
            if self._static_wanted:
                self._send_static()
            while q:
                recv_ns, key, data = q.popleft()
                try:
                    self._send(recv_ns, key, data)
                except Exception as e:  # a bad sample must not end the view
                    log.warning("%s: not shown: %s", key, e)
                self.sent += 1

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(5)
        self.server.stop()


# --- command line ------------------------------------------------------------------------------

DESCRIPTION: Final = (
    "Serve a running namespace to the Foxglove app over its WebSocket protocol (foxglove-sdk): "
    "every key with the recordings' ros2msg schemas and topics, and /tf, /tf_static. Open "
    "connection > Foxglove WebSocket > ws://HOST:PORT in the app. Runs until SIGINT or SIGTERM."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The viewer's flags (also those of ``hil view``)."""
    from runtime.session import add_zenoh_arguments

    p.add_argument("-n", "--namespace", type=cli.namespace, default=DEFAULT_NAMESPACE,
                   help=f"namespace to show (default {DEFAULT_NAMESPACE})")  # fmt: skip
    p.add_argument(
        "--port",
        type=cli.port,
        default=DEFAULT_PORT,
        help=f"WebSocket port (default {DEFAULT_PORT}; 0: a free one, printed)",
    )
    p.add_argument(
        "--host",
        type=cli.nonempty,
        default="127.0.0.1",
        help="address to serve on (default 127.0.0.1: this machine only)",
    )
    p.add_argument("-v", "--verbose", action="store_true")
    add_zenoh_arguments(p, identity="recorder")


def run_args(args: argparse.Namespace) -> int:
    """Serve until SIGINT/SIGTERM; exit 2 if the server or the session cannot start."""
    import zenoh

    from interfaces.errors import ConfigError
    from runtime.cli import stop_on_signals
    from runtime.session import settings_from_args, zenoh_config, zenoh_reason

    stop = stop_on_signals()
    try:
        conf: Any = zenoh_config(settings_from_args(args))
        keys = Keys(args.namespace)
    except (ConfigError, ValueError, FileNotFoundError) as e:
        print(f"view: {e}", file=sys.stderr, flush=True)
        return 2
    try:
        viewer = Viewer(keys, host=args.host, port=args.port)
    except Exception as e:  # the port in use, an address that is not ours
        print(f"view: cannot serve on {args.host}:{args.port}: {e}", file=sys.stderr, flush=True)
        return 2
    try:
        session = zenoh.open(conf)
    except Exception as e:
        viewer.close()
        print(f"view: cannot open the Zenoh session: {zenoh_reason(e)}", file=sys.stderr)
        return 2
    with session:
        sub: Any = session.declare_subscriber(keys.all, viewer.on_sample)
        print(f"foxglove: ws://{args.host}:{viewer.port} ({keys.all})", flush=True)
        stop.wait()
        sub.undeclare()
    viewer.close()
    log.info(
        "served %d samples (%d dropped, at most %d queued)",
        viewer.sent,
        viewer.dropped,
        viewer.most_queued,
    )
    return 0


def view_command(namespace: str, port: int, connect: Sequence[str]) -> list[str]:
    """Command line that starts a viewer process (what ``hil run --foxglove`` launches)."""
    cmd = [sys.executable, "-m", "recordings.view", "-n", namespace, "--port", str(port)]
    for e in connect:
        cmd += ["--connect", e]
    return cmd


def build_parser(prog: str = "python -m recordings.view") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description=DESCRIPTION)
    add_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    from runtime.cli import setup_logging

    args = build_parser().parse_args(argv)
    setup_logging("view", args.verbose)
    return run_args(args)


if __name__ == "__main__":
    sys.exit(main())
