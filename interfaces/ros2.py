"""The contract as rmw_zenoh sees it: topic keys, the sample attachment, graph liveliness tokens.

With ``--ros2 [DOMAIN_ID]`` each service is also a ROS 2 node on rmw_zenoh (the layout of
rmw_zenoh's ``docs/design.md``), so ``ros2 topic list/echo/hz`` and ``ros2 bag record`` on
rmw_zenoh see a running HIL with no bridge:

- every published key also goes out on ``<domain_id>/<key>/<DDS type name>/<RIHS01 hash>``
  (the topic ``/{key}``: ``0/hil/bluerov2/state/nav_msgs::msg::dds_::Odometry_/RIHS01_3cc9...``),
  the same CDR bytes, with the attachment rmw_zenoh subscribers require: sequence number (int64
  LE, from 1), source timestamp (int64 LE, ns since the UNIX epoch), the GID length (one byte,
  16) and the publisher's 16-byte GID;
- every subscribed key is also received on its rmw_zenoh key (samples of this project's own
  mirrors, which also arrive on the plain key, are skipped: their GIDs are those of the
  publishers of the dp-hil nodes, :data:`DP_HIL_NODES`, in the namespace, as their graph tokens
  give them);
- the node and each publisher and subscription declare rmw_zenoh's liveliness tokens
  ``@ros2_lv/<domain>/<zid>/<node_id>/<entity_id>/<kind>/%/<mangled ns>/<node>[/<mangled
  topic>/<type>/<hash>/<qos>]`` (kinds NN, MP, MS; ``/`` mangled as ``%``; the QoS in
  rmw_zenoh's compact form: reliable, volatile, keep last 10); a publisher's GID is, as
  rmw_zenoh computes it, the XXH3 128-bit hash of its token (:func:`gid`).

The keys and tokens are pure functions of names and hashes (tested against an independent
implementation); ``runtime.ros2_node`` declares them on a session and reads ``--ros2``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Final

from interfaces.errors import ConfigError

__all__ = [
    "ATTACHMENT",
    "DP_HIL_NODES",
    "QOS_DEFAULT",
    "TYPE_HASHES",
    "Attachment",
    "Ros2Spec",
    "dds_type_name",
    "entity_token",
    "gid",
    "mangle",
    "node_token",
    "parse_attachment",
    "ros2_from_dict",
    "topic_key",
]

ATTACHMENT: Final = struct.Struct("<qqB16s")
"""sequence number, source timestamp (ns), GID length (16), GID."""
GID_LEN: Final = 16
DP_HIL_NODES: Final = frozenset({"plant_service", "dp_service"})
"""The ROS 2 nodes the services are: a sample from one of their publishers on an rmw_zenoh key
is a mirror (its plain twin comes too), and is skipped."""
QOS_DEFAULT: Final = "::,10:,:,:,,"
"""rmw_zenoh's compact QoS of a reliable, volatile, keep-last-10 endpoint (the defaults but the
depth, as rmw_zenoh writes them)."""
MAX_DOMAIN_ID: Final = 232

TYPE_HASHES: Final[dict[str, str]] = {
    "nav_msgs/msg/Odometry": (
        "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
    ),
    "geometry_msgs/msg/WrenchStamped": (
        "RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77"
    ),
    "geometry_msgs/msg/PoseStamped": (
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
    ),
    "tf2_msgs/msg/TFMessage": (
        "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
    ),
    "rosgraph_msgs/msg/Clock": (
        "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564"
    ),
    "dp_hil_msgs/msg/ControllerStatus": (
        "RIHS01_5da0898c342d558f07d0da51f98573aa5ba63be9c598731bf4690601f4e9e77f"
    ),
    "dp_hil_msgs/msg/ThrusterCommand": (
        "RIHS01_c480485c2e19ad3217db8417fa22462c9ea243c074c5d08b5899b63e63bef860"
    ),
    "dp_hil_msgs/msg/BridgeStatus": (
        "RIHS01_13b759148b392981d576fa0a3cbb49547bb4bde88387513a979ab0ff624a65bc"
    ),
    "dp_hil_msgs/msg/ControllerInput": (
        "RIHS01_899f083bdfe464400f95f096d8c593b7b32e093a266934f246ed6fdad043a1e9"
    ),
    "dp_hil_msgs/msg/LivelinessEvent": (
        "RIHS01_02249fcb6b44dda1e0bc200408b901d4e71445a70bd17166dd64151f08cf40f4"
    ),
    "dp_hil_msgs/msg/RawSample": (
        "RIHS01_397d61016cd3d00d209421c675bacbf37de93069ec4379366f8ddc580839302e"
    ),
}
"""RIHS01 hash of every type a recording or a live rmw_zenoh topic carries, by type name. The
standard types' are the public Jazzy values; all of them are what an independent implementation
(rosbags) computes from the schema texts, which tests/recordings/test_rosbags.py checks: a change
to a .msg file fails it until this table is updated."""


def dds_type_name(ros_type: str) -> str:
    """``pkg/msg/Type`` -> ``pkg::msg::dds_::Type_``, the DDS name rmw_zenoh keys carry.

    Raises:
        ValueError: ``ros_type`` is not ``package/msg/Type``.
    """
    parts = ros_type.split("/")
    if len(parts) != 3 or not all(parts):
        msg = f"ros_type: expected package/msg/Type, got {ros_type!r}"
        raise ValueError(msg)
    pkg, sub, name = parts
    return f"{pkg}::{sub}::dds_::{name}_"


def mangle(name: str) -> str:
    """A name as a liveliness token chunk: each '/' as '%' (an empty name: '%')."""
    return name.replace("/", "%") if name else "%"


def topic_key(domain_id: int, key: str, ros_type: str, type_hash: str) -> str:
    """The rmw_zenoh key of the topic ``/{key}``."""
    return f"{domain_id}/{key}/{dds_type_name(ros_type)}/{type_hash}"


def node_token(domain_id: int, zid: str, node_id: int, namespace: str, node: str) -> str:
    """Liveliness token of a node (``namespace`` with its leading '/')."""
    return f"@ros2_lv/{domain_id}/{zid}/{node_id}/{node_id}/NN/%/{mangle(namespace)}/{node}"


def entity_token(domain_id: int, zid: str, node_id: int, entity_id: int, kind: str,
                 namespace: str, node: str, topic: str, ros_type: str, type_hash: str,
                 qos: str = QOS_DEFAULT) -> str:  # fmt: skip
    """Liveliness token of a publisher (``MP``) or subscription (``MS``) of ``node``."""
    return (
        f"@ros2_lv/{domain_id}/{zid}/{node_id}/{entity_id}/{kind}/%/{mangle(namespace)}/{node}/"
        f"{mangle(topic)}/{dds_type_name(ros_type)}/{type_hash}/{qos}"
    )


def gid(token: str) -> bytes:
    """An entity's GID, as rmw_zenoh makes it from its liveliness token: XXH3-128 of the token,
    its low 64 bits then its high 64 bits, each little-endian (rmw_zenoh's
    rmw_zenoh_cpp/src/detail/liveliness_utils.cpp, ``Entity::Entity``: ``simplified_XXH3_128bits``
    of ``liveliness_keyexpr_``, then ``memcpy`` of ``low64`` and ``high64``; the hash is the
    standard XXH3-128 with the default secret and seed 0, rmw_zenoh_cpp/src/detail/
    simplified_xxhash3.cpp)."""
    import xxhash

    return int(xxhash.xxh3_128_intdigest(token.encode())).to_bytes(GID_LEN, "little")


@dataclass(frozen=True, slots=True)
class Attachment:
    """What an rmw_zenoh publisher attaches to each sample."""

    sequence: int
    source_timestamp_ns: int
    gid: bytes

    def to_bytes(self) -> bytes:
        return ATTACHMENT.pack(self.sequence, self.source_timestamp_ns, GID_LEN, self.gid)


def parse_attachment(data: bytes) -> Attachment:
    """The attachment of an rmw_zenoh sample.

    Raises:
        ValueError: wrong length or GID length.
    """
    if len(data) != ATTACHMENT.size:
        msg = f"attachment: expected {ATTACHMENT.size} bytes, got {len(data)}"
        raise ValueError(msg)
    seq, ts, n, gid = ATTACHMENT.unpack(data)
    if n != GID_LEN:
        msg = f"attachment: expected a GID of {GID_LEN} bytes, got length {n}"
        raise ValueError(msg)
    return Attachment(seq, ts, gid)


@dataclass(frozen=True, slots=True)
class Ros2Spec:
    """A scenario's ``[ros2]`` table: be ROS 2 nodes on rmw_zenoh, and in which domain.

    Attributes:
        enabled: also publish and subscribe on the rmw_zenoh keys (``enabled``, default true
            when the table is there; ``--ros2`` turns it on whatever the file says).
        domain_id: 0..232 (``domain_id``); None: ``ROS_DOMAIN_ID`` at start, else 0.
    """

    enabled: bool = False
    domain_id: int | None = None


_SPEC_KEYS: Final = ("enabled", "domain_id")


def ros2_from_dict(d: object, path: str) -> Ros2Spec:
    """The ``[ros2]`` table (keys ``enabled``, ``domain_id``); an absent table: not enabled.

    Raises:
        ConfigError: naming the file and the field.
    """
    if d is None:
        return Ros2Spec()
    if not isinstance(d, dict):
        msg = f"{path}: ros2: expected a table, got {d!r}"
        raise ConfigError(msg)
    unknown = sorted(set(d) - set(_SPEC_KEYS))
    if unknown:
        msg = f"{path}: ros2.{unknown[0]}: unknown key (expected one of {', '.join(_SPEC_KEYS)})"
        raise ConfigError(msg)
    enabled = d.get("enabled", True)
    if not isinstance(enabled, bool):
        msg = f"{path}: ros2.enabled: expected true or false, got {enabled!r}"
        raise ConfigError(msg)
    domain = d.get("domain_id")
    if domain is not None and (isinstance(domain, bool) or not isinstance(domain, int)
                               or not 0 <= domain <= MAX_DOMAIN_ID):  # fmt: skip
        msg = f"{path}: ros2.domain_id: expected an integer 0..{MAX_DOMAIN_ID}, got {domain!r}"
        raise ConfigError(msg)
    return Ros2Spec(enabled=enabled, domain_id=domain)
