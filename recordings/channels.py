"""How a Zenoh key becomes an MCAP channel: topic, schema, encodings and rosbag2's metadata.

| key | MCAP topic | schema (ros2msg) |
|---|---|---|
| {ns}/state | /{ns}/state | nav_msgs/msg/Odometry |
| {ns}/wrench | /{ns}/wrench | geometry_msgs/msg/WrenchStamped |
| {ns}/plant/applied_wrench | /{ns}/plant/applied_wrench | geometry_msgs/msg/WrenchStamped |
| {ns}/plant/truth | /{ns}/plant/truth | nav_msgs/msg/Odometry |
| {ns}/setpoint | /{ns}/setpoint | geometry_msgs/msg/PoseStamped |
| {ns}/controller/status | /{ns}/controller/status | dp_hil_msgs/msg/ControllerStatus |
| {ns}/controller/input | /{ns}/controller/input | dp_hil_msgs/msg/ControllerInput |
| {ns}/thrusters | /{ns}/thrusters | dp_hil_msgs/msg/ThrusterCommand |
| {ns}/bridge/status | /{ns}/bridge/status | dp_hil_msgs/msg/BridgeStatus |
| any other key | /{key} | dp_hil_msgs/msg/RawSample: the key and the payload as received |

The topic is the key with a leading '/', the ROS 2 spelling Foxglove's message paths expect; the
key itself is kept in the channel's metadata (``zenoh_key``). The recorder also writes channels of
its own, marked ``derived = "true"`` in their metadata (``hil play`` does not republish them):
``/tf`` and ``/tf_static`` (tf2_msgs/msg/TFMessage, see :mod:`recordings.tf`),
``/{ns}/setpoint/scheduled`` (the scenario's setpoint steps as the controller applies them,
PoseStamped), ``/{ns}/alive`` (liveliness tokens appearing and going away,
dp_hil_msgs/msg/LivelinessEvent) and, in a lockstep recording, ``/clock``
(rosgraph_msgs/msg/Clock, the simulated time of each state).

Every channel is CDR with a ``ros2msg`` schema and carries what rosbag2's MCAP storage plugin
writes and reads: ``offered_qos_profiles`` (YAML, rosbag2 metadata version 9: policy names as
strings, as Jazzy and later write and read them, rosbag2_storage/src/rosbag2_storage/qos.cpp;
Humble reads only integers there)
and ``topic_type_hash`` (RIHS01). The file also holds
rosbag2's ``rosbag2`` metadata record with ``ROS_DISTRO`` (:data:`ROS_DISTRO`).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Final, cast

from interfaces.cdr import CdrReader, CdrWriter, encode_string
from interfaces.errors import EncodingError
from interfaces.keys import Keys
from interfaces.layouts import STAMP_AT
from interfaces.messages import (
    CLOCK_SCHEMA,
    LIVELINESS_EVENT_SCHEMA,
    RAW_SAMPLE_SCHEMA,
    BridgeStatus,
    ControllerInput,
    ControllerStatus,
    Message,
    Setpoint,
    ThrusterCommand,
    VehicleState,
    Wrench,
)
from interfaces.ros2 import TYPE_HASHES

__all__ = [
    "CDR",
    "CLOCK",
    "DERIVED",
    "LIVELINESS_EVENT",
    "OCTET_STREAM",
    "QOS_KEY",
    "QOS_RELIABLE",
    "QOS_TRANSIENT_LOCAL",
    "RAW_SAMPLE",
    "ROS2MSG",
    "ROSBAG2_RECORD",
    "ROS_DISTRO",
    "TYPE_HASHES",
    "TYPE_HASH_KEY",
    "ZENOH_KEY",
    "ChannelSpec",
    "TypeSpec",
    "channel_spec",
    "decode_raw_sample",
    "encode_clock",
    "encode_liveliness_event",
    "encode_raw_sample",
    "key_of_topic",
    "message_types",
    "ros_metadata",
    "stamp_ns_of",
    "topic_of_key",
]

# Encodings by their MCAP well-known names (mcap.well_known spells the same strings).
ROS2MSG: Final = "ros2msg"
"""Schema encoding of ROS 2 .msg text."""
CDR: Final = "cdr"
"""Message encoding of ROS 2 CDR payloads."""
OCTET_STREAM: Final = "application/octet-stream"
"""Message encoding older recordings gave a key of unknown type (no schema)."""

ZENOH_KEY: Final = "zenoh_key"
"""Channel metadata: the Zenoh key expression the channel's samples were received on."""
DERIVED: Final = "derived"
"""Channel metadata ``"true"``: written by the recorder, not received (hil play skips it)."""
QOS_KEY: Final = "offered_qos_profiles"
"""Channel metadata rosbag2 reads the publishers' QoS from (``ros2 bag play`` offers it)."""
TYPE_HASH_KEY: Final = "topic_type_hash"
"""Channel metadata rosbag2 reads the type's RIHS01 hash from."""
ROSBAG2_RECORD: Final = "rosbag2"
"""Name of the metadata record rosbag2 writes into every MCAP file (key ``ROS_DISTRO``)."""
ROS_DISTRO: Final = "jazzy"
"""The ROS 2 distribution whose formats the recordings follow (QoS YAML, type hashes)."""

_INFINITE: Final = "\n    sec: 9223372036\n    nsec: 854775807"  # RMW_DURATION_INFINITE


def _qos(durability: str, depth: int) -> str:
    """One offered QoS profile as rosbag2 writes it (a YAML list of one profile)."""
    return (
        f"- history: keep_last\n  depth: {depth}\n  reliability: reliable\n"
        f"  durability: {durability}\n  deadline:{_INFINITE}\n  lifespan:{_INFINITE}\n"
        f"  liveliness: automatic\n  liveliness_lease_duration:{_INFINITE}\n"
        "  avoid_ros_namespace_conventions: false\n"
    )


QOS_RELIABLE: Final = _qos("volatile", 10)
"""Every key's publisher: reliable (Zenoh's reliable channel), volatile, keep last 10."""
QOS_TRANSIENT_LOCAL: Final = _qos("transient_local", 1)
"""``/tf_static``: latched, so tf2's static listeners that join late still get it."""


@dataclass(frozen=True, slots=True)
class TypeSpec:
    """A ROS 2 message type: its name, ros2msg schema text and RIHS01 type hash."""

    name: str
    schema_text: str

    @property
    def type_hash(self) -> str:
        return TYPE_HASHES[self.name]


LIVELINESS_EVENT: Final = TypeSpec("dp_hil_msgs/msg/LivelinessEvent", LIVELINESS_EVENT_SCHEMA)
RAW_SAMPLE: Final = TypeSpec("dp_hil_msgs/msg/RawSample", RAW_SAMPLE_SCHEMA)
CLOCK: Final = TypeSpec("rosgraph_msgs/msg/Clock", CLOCK_SCHEMA)


def ros_metadata(qos: str = QOS_RELIABLE, type_hash: str = "") -> dict[str, str]:
    """The channel metadata rosbag2 reads: offered QoS and type hash."""
    return {QOS_KEY: qos, TYPE_HASH_KEY: type_hash}


def encode_liveliness_event(stamp_ns: int, key: str, alive: bool) -> bytes:
    """dp_hil_msgs/msg/LivelinessEvent CDR payload."""
    w = CdrWriter()
    w.header(stamp_ns, encode_string("", "header.frame_id"))
    w.string(encode_string(key, "key"))
    w.uint8(1 if alive else 0)
    return w.to_bytes()


def encode_raw_sample(key: str, payload: bytes) -> bytes:
    """dp_hil_msgs/msg/RawSample CDR payload: the key and the bytes as received."""
    w = CdrWriter()
    w.string(encode_string(key, "key"))
    w.octet_sequence(payload)
    return w.to_bytes()


def decode_raw_sample(data: bytes) -> tuple[str, bytes]:
    """(key, payload) of a dp_hil_msgs/msg/RawSample CDR payload.

    Raises:
        EncodingError: a truncated or malformed payload.
    """
    r = CdrReader(data, RAW_SAMPLE.name)
    raw = r.octet_sequence("key")
    if not raw or raw[-1] != 0:
        msg = f"{RAW_SAMPLE.name}: key: expected a NUL-terminated string"
        raise EncodingError(msg)
    return raw[:-1].decode("utf-8", errors="replace"), bytes(r.octet_sequence("payload"))


def encode_clock(stamp_ns: int) -> bytes:
    """rosgraph_msgs/msg/Clock CDR payload of a simulated time, ns."""
    w = CdrWriter()
    w.header(stamp_ns, b"")  # a Time is the first 8 bytes of a Header: the same alignment
    return w.to_bytes()[:12]


@dataclass(frozen=True, slots=True)
class ChannelSpec:
    """An MCAP channel for one Zenoh key.

    Attributes:
        key: the Zenoh key expression.
        topic: the MCAP topic ('/' + key).
        schema_name: ROS 2 type, e.g. ``nav_msgs/msg/Odometry`` ("" for an unknown key).
        schema_encoding: ``ros2msg``, or "" (no schema).
        schema_text: full ros2msg definition text ("" for none).
        message_encoding: ``cdr``.
        stamped: True when the payload starts with a std_msgs/Header (its stamp is the
            message's time); False for a key of unknown type, whose payload is wrapped in a
            dp_hil_msgs/msg/RawSample (:func:`encode_raw_sample`).
        type_hash: RIHS01 hash of the type.
    """

    key: str
    topic: str
    schema_name: str
    schema_encoding: str
    schema_text: str
    message_encoding: str
    stamped: bool
    type_hash: str


def message_types(keys: Keys) -> dict[str, type[Message]]:
    """The message type published on each known key of ``keys``' namespace."""
    return {
        keys.state: VehicleState,
        keys.wrench: Wrench,
        keys.applied_wrench: Wrench,
        keys.truth: VehicleState,
        keys.setpoint: Setpoint,
        keys.controller_status: ControllerStatus,
        keys.controller_input: ControllerInput,
        keys.thrusters: ThrusterCommand,
        keys.bridge_status: BridgeStatus,
    }


def topic_of_key(key: str) -> str:
    """MCAP topic of a Zenoh key: the key with a leading '/'."""
    return key if key.startswith("/") else "/" + key


def key_of_topic(topic: str) -> str:
    """Zenoh key of an MCAP topic written by :func:`topic_of_key`."""
    return topic[1:] if topic.startswith("/") else topic


def channel_spec(key: str, types: dict[str, type[Message]]) -> ChannelSpec:
    """The channel of ``key``: typed if ``types`` (:func:`message_types`) knows it, else a
    dp_hil_msgs/msg/RawSample channel."""
    cls = types.get(key)
    if cls is None:
        return ChannelSpec(
            key=key,
            topic=topic_of_key(key),
            schema_name=RAW_SAMPLE.name,
            schema_encoding=ROS2MSG,
            schema_text=RAW_SAMPLE.schema_text,
            message_encoding=CDR,
            stamped=False,
            type_hash=RAW_SAMPLE.type_hash,
        )
    return ChannelSpec(
        key=key,
        topic=topic_of_key(key),
        schema_name=cls.ros_type,
        schema_encoding=ROS2MSG,
        schema_text=cls.schema_text,
        message_encoding=CDR,
        stamped=True,
        type_hash=TYPE_HASHES[cls.ros_type],
    )


_TIME: Final = struct.Struct("<iI")
_MAX_NANOSEC: Final = 1_000_000_000


def stamp_ns_of(data: bytes, default: int) -> int:
    """header.stamp, ns, of a CDR payload that starts with a std_msgs/Header; else ``default``.

    Reads only the 8 bytes after the 4-byte encapsulation header (int32 sec, uint32 nanosec);
    it does not decode or validate the rest (the recorder stores payloads as received).
    """
    if len(data) < STAMP_AT + 8 or data[1] != 1:  # too short, or not little-endian CDR
        return default
    sec, nanosec = cast("tuple[int, int]", _TIME.unpack_from(data, STAMP_AT))
    if sec < 0 or nanosec >= _MAX_NANOSEC:
        return default
    return sec * _MAX_NANOSEC + nanosec
