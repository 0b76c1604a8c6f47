"""How a Zenoh key becomes an MCAP channel: topic, schema and encodings.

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
| any other key | /{key} | none: schema encoding "", message encoding application/octet-stream |

The topic is the key with a leading '/', the ROS 2 spelling Foxglove's message paths expect; the
key itself is kept in the channel's metadata (``zenoh_key``). The recorder also writes channels of
its own, marked ``derived = "true"`` in their metadata (``hil play`` does not republish them):
``/tf`` and ``/tf_static`` (tf2_msgs/msg/TFMessage, see :mod:`recordings.tf`),
``/{ns}/setpoint/scheduled`` (the scenario's setpoint steps as the controller applies them,
PoseStamped) and ``/{ns}/alive`` (liveliness tokens appearing and disappearing, JSON).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Final

from interfaces.keys import Keys
from interfaces.messages import (
    BridgeStatus,
    ControllerInput,
    ControllerStatus,
    Message,
    Setpoint,
    ThrusterCommand,
    VehicleState,
    Wrench,
)

__all__ = [
    "CDR",
    "DERIVED",
    "JSON",
    "JSON_SCHEMA",
    "LIVELINESS_SCHEMA",
    "OCTET_STREAM",
    "ROS2MSG",
    "ZENOH_KEY",
    "ChannelSpec",
    "channel_spec",
    "key_of_topic",
    "message_types",
    "stamp_ns_of",
    "topic_of_key",
]

# Encodings by their MCAP well-known names (mcap.well_known spells the same strings).
ROS2MSG: Final = "ros2msg"
"""Schema encoding of ROS 2 .msg text."""
CDR: Final = "cdr"
"""Message encoding of ROS 2 CDR payloads."""
JSON: Final = "json"
"""Message encoding of the liveliness log."""
JSON_SCHEMA: Final = "jsonschema"
"""Schema encoding of the liveliness log."""
OCTET_STREAM: Final = "application/octet-stream"
"""Message encoding of a key whose payload type is unknown (no schema)."""

ZENOH_KEY: Final = "zenoh_key"
"""Channel metadata: the Zenoh key expression the channel's samples were received on."""
DERIVED: Final = "derived"
"""Channel metadata ``"true"``: written by the recorder, not received (hil play skips it)."""

LIVELINESS_SCHEMA: Final = (
    '{"type": "object", "title": "dp_hil/LivelinessEvent", "properties": {'
    '"key": {"type": "string", "description": "liveliness token key, {ns}/alive/{role}"}, '
    '"alive": {"type": "boolean", "description": "true: token appeared; false: it went away"}}}'
)
"""JSON schema of the ``/{ns}/alive`` channel's messages."""


@dataclass(frozen=True, slots=True)
class ChannelSpec:
    """An MCAP channel for one Zenoh key.

    Attributes:
        key: the Zenoh key expression.
        topic: the MCAP topic ('/' + key).
        schema_name: ROS 2 type, e.g. ``nav_msgs/msg/Odometry`` ("" for an unknown key).
        schema_encoding: ``ros2msg``, or "" (no schema).
        schema_text: full ros2msg definition text ("" for none).
        message_encoding: ``cdr`` or ``application/octet-stream``.
        stamped: True when the payload starts with a std_msgs/Header (publish time = its stamp).
    """

    key: str
    topic: str
    schema_name: str
    schema_encoding: str
    schema_text: str
    message_encoding: str
    stamped: bool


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
    """The channel of ``key``: typed if ``types`` (:func:`message_types`) knows it, else raw."""
    cls = types.get(key)
    if cls is None:
        return ChannelSpec(
            key=key,
            topic=topic_of_key(key),
            schema_name="",
            schema_encoding="",
            schema_text="",
            message_encoding=OCTET_STREAM,
            stamped=False,
        )
    return ChannelSpec(
        key=key,
        topic=topic_of_key(key),
        schema_name=cls.ros_type,
        schema_encoding=ROS2MSG,
        schema_text=cls.schema_text,
        message_encoding=CDR,
        stamped=True,
    )


_TIME: Final = struct.Struct("<iI")
_MAX_NANOSEC: Final = 1_000_000_000


def stamp_ns_of(data: bytes, default: int) -> int:
    """header.stamp, ns, of a CDR payload that starts with a std_msgs/Header; else ``default``.

    Reads only the 8 bytes after the 4-byte encapsulation header (int32 sec, uint32 nanosec);
    it does not decode or validate the rest (the recorder stores payloads as received).
    """
    if len(data) < 12 or data[1] != 1:  # too short, or not little-endian CDR
        return default
    sec: int
    nanosec: int
    sec, nanosec = _TIME.unpack_from(data, 4)
    if sec < 0 or nanosec >= _MAX_NANOSEC:
        return default
    return sec * _MAX_NANOSEC + nanosec
