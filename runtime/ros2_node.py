"""ROS 2 on rmw_zenoh at run time: the ``--ros2`` flag and the node that declares the rmw_zenoh
keys, attachments and graph tokens of ``interfaces.ros2`` on a Zenoh session.

:class:`Ros2Node` mirrors each publisher on its rmw_zenoh key, subscribes there too (skipping
the project's own mirrors, known by their GIDs from the graph tokens) and declares the node's
liveliness tokens; :func:`ros2_domain` decides from ``--ros2``, a scenario's ``[ros2]`` table and
``ROS_DOMAIN_ID`` whether a service is a node and in which domain.
"""

from __future__ import annotations

import argparse
import itertools
import os
import threading
import time
from collections.abc import Callable
from typing import Any, Final

from interfaces.errors import ConfigError
from interfaces.keys import Keys
from interfaces.ros2 import (
    ATTACHMENT,
    DP_HIL_NODES,
    MAX_DOMAIN_ID,
    Attachment,
    Ros2Spec,
    entity_token,
    gid,
    mangle,
    node_token,
    topic_key,
)

__all__ = ["Ros2Node", "add_ros2_argument", "domain_id_from", "ros2_domain"]


def domain_id_from(text: str | None) -> int:
    """``--ros2`` value: a domain id 0..232; none given: ``ROS_DOMAIN_ID``, else 0.

    Raises:
        ValueError: not an integer in range.
    """
    raw = text if text is not None else os.environ.get("ROS_DOMAIN_ID", "0") or "0"
    try:
        d = int(raw)
    except ValueError:
        d = -1
    if not 0 <= d <= MAX_DOMAIN_ID:
        msg = f"expected a ROS 2 domain id 0..{MAX_DOMAIN_ID}, got {raw!r}"
        raise ValueError(msg)
    return d


_FROM_ENV: Final = "env"


def _domain_arg(text: str) -> str:
    if text != _FROM_ENV:  # that one is read at start (ros2_domain)
        try:
            domain_id_from(text)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    return text


def add_ros2_argument(parser: argparse.ArgumentParser) -> None:
    """``--ros2 [DOMAIN_ID]``: also be a ROS 2 node on rmw_zenoh (see :func:`ros2_domain`)."""
    parser.add_argument(
        "--ros2", nargs="?", const=_FROM_ENV, type=_domain_arg, default=None, metavar="DOMAIN_ID",
        help="also publish and subscribe the topics on their rmw_zenoh keys, with rmw_zenoh's "
        "attachment and graph tokens, so ROS 2 nodes on rmw_zenoh see them (domain id 0..232; "
        "default: the scenario's [ros2] domain_id, else ROS_DOMAIN_ID, else 0); without it the "
        "scenario's [ros2] table decides",
    )  # fmt: skip


def ros2_domain(args: argparse.Namespace, spec: Ros2Spec | None = None) -> int | None:
    """The domain id to be a ROS 2 node in, or None: not one.

    ``--ros2 N`` wins; ``--ros2`` alone takes the file's ``domain_id``; without the flag the
    scenario's ``[ros2]`` table decides. A domain named nowhere is ``ROS_DOMAIN_ID``, else 0.

    Raises:
        ConfigError: the domain comes from a bad ``ROS_DOMAIN_ID``.
    """
    value = getattr(args, "ros2", None)
    if value is not None and value != _FROM_ENV:
        return domain_id_from(value)
    if value is None and (spec is None or not spec.enabled):
        return None
    if spec is not None and spec.domain_id is not None:
        return spec.domain_id
    try:
        return domain_id_from(None)
    except ValueError as e:
        msg = f"{'--ros2' if value is not None else '[ros2]'}: ROS_DOMAIN_ID: {e}"
        raise ConfigError(msg) from None


class _Mirror:
    """A publisher's rmw_zenoh twin: ``put(payload)`` puts on the plain key, then on the
    rmw_zenoh key with the attachment. Same ``put`` as a Zenoh publisher."""

    def __init__(self, plain: Any, ros: Any, gid: bytes) -> None:
        self._plain = plain
        self._ros = ros
        self._gid = gid
        self._seq = itertools.count(1)
        self._lock = threading.Lock()

    def put(self, payload: bytes, **kwargs: Any) -> None:
        self._plain.put(payload, **kwargs)
        with self._lock:  # sequence numbers in the order the samples go out
            att = Attachment(next(self._seq), time.time_ns(), self._gid).to_bytes()
            self._ros.put(payload, attachment=att)

    def undeclare(self) -> None:
        self._ros.undeclare()
        self._plain.undeclare()


class _Graph:
    """The GIDs of the dp-hil nodes' publishers in a namespace, from their graph tokens."""

    def __init__(self, session: Any, domain_id: int, namespace: str) -> None:
        self._mangled_ns = mangle(namespace)
        self.gids: set[bytes] = set()
        self._lock = threading.Lock()
        space = f"@ros2_lv/{domain_id}/**"
        self._sub = session.liveliness().declare_subscriber(space, self._on_token)
        for reply in session.liveliness().get(space, timeout=2.0):  # the tokens there already
            if reply.ok is not None:
                self._on_token(reply.ok)

    def _on_token(self, sample: Any) -> None:
        import zenoh

        token = str(sample.key_expr)
        parts = token.split("/")
        if len(parts) < 9 or parts[5] != "MP" or parts[7] != self._mangled_ns:
            return
        if parts[8] not in DP_HIL_NODES:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.gids.add(gid(token))
            else:
                self.gids.discard(gid(token))

    def is_mirror(self, sample: Any) -> bool:
        """Whether an rmw_zenoh sample comes from a dp-hil publisher (its plain twin comes too)."""
        att = sample.attachment
        if att is None:
            return False
        raw = att.to_bytes()
        return len(raw) == ATTACHMENT.size and raw[17:] in self.gids

    def close(self) -> None:
        self._sub.undeclare()


class _ForeignQueue:
    """A ring-channel subscriber's ``try_recv`` without the dp-hil mirrors."""

    def __init__(self, sub: Any, graph: _Graph) -> None:
        self._sub = sub
        self._graph = graph

    def try_recv(self) -> Any:
        while (sample := self._sub.try_recv()) is not None:
            if not self._graph.is_mirror(sample):
                return sample
        return None

    def undeclare(self) -> None:
        self._sub.undeclare()


class Ros2Node:
    """One ROS 2 node on rmw_zenoh for a service: ``publisher`` wraps a Zenoh publisher so each
    put also goes out on the rmw_zenoh key; ``subscribe`` also receives a key from ROS 2 nodes.
    The node token is declared at once; each entity's token with it."""

    def __init__(self, session: Any, keys: Keys, node: str, domain_id: int) -> None:
        self._session = session
        self._domain = domain_id
        self._zid = str(session.zid())
        self._ns = "/" + keys.namespace
        self._node = node
        self._ids = itertools.count(1)
        self._graph = _Graph(session, domain_id, self._ns)
        self._tokens = [session.liveliness().declare_token(
            node_token(domain_id, self._zid, 0, self._ns, node))]  # fmt: skip
        self._subs: list[Any] = []

    def _token(self, kind: str, key: str, ros_type: str, type_hash: str) -> str:
        token = entity_token(self._domain, self._zid, 0, next(self._ids), kind, self._ns,
                             self._node, "/" + key, ros_type, type_hash)  # fmt: skip
        self._tokens.append(self._session.liveliness().declare_token(token))
        return token

    def publisher(self, plain: Any, key: str, ros_type: str, type_hash: str,
                  **options: Any) -> _Mirror:  # fmt: skip
        """``plain`` (declared on ``key``) and its twin on the rmw_zenoh key."""
        ros = self._session.declare_publisher(
            topic_key(self._domain, key, ros_type, type_hash), **options
        )
        token = self._token("MP", key, ros_type, type_hash)
        if self._node in DP_HIL_NODES:  # our own, before any sample of it can come back
            self._graph.gids.add(gid(token))
        return _Mirror(plain, ros, gid(token))

    def subscribe(self, key: str, ros_type: str, type_hash: str,
                  callback: Callable[[Any], None]) -> None:  # fmt: skip
        """Also hand ``callback`` the samples ROS 2 nodes publish on ``key``'s rmw_zenoh key."""

        def foreign_only(sample: Any) -> None:
            if not self._graph.is_mirror(sample):  # a mirror's plain twin comes on the plain key
                callback(sample)

        self._subs.append(self._session.declare_subscriber(
            topic_key(self._domain, key, ros_type, type_hash), foreign_only))  # fmt: skip
        self._token("MS", key, ros_type, type_hash)

    def queue(self, key: str, ros_type: str, type_hash: str, capacity: int) -> Any:
        """A subscriber on ``key``'s rmw_zenoh key whose newest ``capacity`` samples wait in
        Zenoh (a ring channel); its ``try_recv`` skips the dp-hil mirrors."""
        import zenoh

        sub = self._session.declare_subscriber(topic_key(self._domain, key, ros_type, type_hash),
                                               zenoh.handlers.RingChannel(capacity))  # fmt: skip
        self._subs.append(sub)
        self._token("MS", key, ros_type, type_hash)
        return _ForeignQueue(sub, self._graph)

    def close(self) -> None:
        self._graph.close()
        for s in self._subs:
            s.undeclare()
        for t in self._tokens:
            t.undeclare()
        self._subs = []
        self._tokens = []
