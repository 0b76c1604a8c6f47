"""tf2_msgs/msg/TFMessage in CDR: the frame tree a recording carries so Foxglove draws it right.

Foxglove's 3D panel, like RViz, is z-up (REP 103: x east, y north, z up, "ENU"). The vehicle's
world frame is NED (x north, y east, z down) and its body frame FRD (x forward, y starboard,
z down), so drawn as they are the vehicle would appear upside down under a flipped sky. The
recorder therefore writes this tree:

    map (ENU, z up; the display's fixed frame)
     └── ned             static: p_map = R_map_ned p_ned, R_map_ned = [[0,1,0],[1,0,0],[0,0,-1]]
          └── base_link_frd   per state: translation = NED position (m), rotation = body->NED q
               └── base_link  static: FLU body (x forward, y port, z up), 180 deg about x
          └── setpoint        per setpoint change: the desired pose, like the body's

R_map_ned swaps x and y and flips z (NED -> ENU). It is a proper rotation (det +1): 180 deg about
the axis (1, 1, 0)/sqrt(2), quaternion (x, y, z, w) = (1/sqrt 2, 1/sqrt 2, 0, 0). A rotation of
180 deg about x alone (north-west-up) would also be z-up, but with east on -y, not the ROS way.
The FRD -> FLU step is the same 180 deg about x that turns NED into NWU: R = diag(1, -1, -1),
quaternion (1, 0, 0, 0).

Each transform's header.stamp is the stamp of the state it came from (the same time base as the
Odometry it mirrors); static transforms carry the first state's stamp. Foxglove clamps lookups
outside the stamps' range to the nearest transform, so the pose shown is the latest one played.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Final

from interfaces.cdr import ENCAPSULATION_HEADER, HEADER_SIZE, CdrWriter, encode_string
from interfaces.layouts import ODOMETRY, STAMP_AT, STRINGS_AT
from interfaces.messages import BODY_FRAME, WORLD_FRAME, VehicleState

__all__ = [
    "FLU_BODY_FRAME",
    "MAP_FRAME",
    "Q_FRD_FLU",
    "Q_MAP_NED",
    "SETPOINT_FRAME",
    "TF_MESSAGE_SCHEMA",
    "TF_MESSAGE_TYPE",
    "Transform",
    "body_transform",
    "encode_tf_message",
    "static_transforms",
    "tf_from_odometry",
]

TF_MESSAGE_TYPE: Final = "tf2_msgs/msg/TFMessage"
_SEP: Final = "=" * 80 + "\n"
TF_MESSAGE_SCHEMA: Final = (
    "geometry_msgs/TransformStamped[] transforms\n"
    f"{_SEP}MSG: geometry_msgs/TransformStamped\n"
    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n"
    f"{_SEP}MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
    f"{_SEP}MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
    f"{_SEP}MSG: geometry_msgs/Transform\n"
    "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n"
    f"{_SEP}MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
    f"{_SEP}MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
)
"""Full ros2msg text of tf2_msgs/msg/TFMessage, dependencies in order of first use."""

MAP_FRAME: Final = "map"
"""The z-up (ENU) display frame at the NED origin."""
FLU_BODY_FRAME: Final = "base_link"
"""The body frame in the ROS convention: x forward, y port (left), z up."""
SETPOINT_FRAME: Final = "setpoint"
"""The desired body pose in the world frame, whenever the setpoint changes."""

_H: Final = math.sqrt(0.5)
Q_MAP_NED: Final = (_H, _H, 0.0, 0.0)
"""(x, y, z, w) of the rotation NED -> ENU (``ned`` relative to ``map``)."""
Q_FRD_FLU: Final = (1.0, 0.0, 0.0, 0.0)
"""(x, y, z, w) of the rotation FLU -> FRD (``base_link`` relative to ``base_link_frd``)."""


@dataclass(frozen=True, slots=True)
class Transform:
    """One geometry_msgs/TransformStamped: the pose of ``child_frame_id`` in ``frame_id``.

    Attributes:
        stamp_ns: header.stamp, ns (>= 0).
        frame_id: the parent frame.
        child_frame_id: the child frame.
        translation: (x, y, z) of the child's origin in the parent frame, m.
        rotation: (x, y, z, w) unit quaternion rotating child-frame vectors into the parent.
    """

    stamp_ns: int
    frame_id: str
    child_frame_id: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]


def encode_tf_message(transforms: Sequence[Transform]) -> bytes:
    """tf2_msgs/msg/TFMessage CDR payload (header ``00 01 00 00``) of ``transforms``.

    Raises:
        ValueError: a frame id that is not a valid string (names the field), or a stamp < 0.
    """
    w = CdrWriter()
    w.uint32(len(transforms))
    for i, t in enumerate(transforms):
        if t.stamp_ns < 0:
            msg = f"transforms[{i}].stamp_ns: expected >= 0, got {t.stamp_ns}"
            raise ValueError(msg)
        w.header(t.stamp_ns, encode_string(t.frame_id, f"transforms[{i}].header.frame_id"))
        w.string(encode_string(t.child_frame_id, f"transforms[{i}].child_frame_id"))
        w.float64_array([*t.translation, *t.rotation])
    return w.to_bytes()


def static_transforms(
    stamp_ns: int, *, world_frame: str = WORLD_FRAME, body_frame: str = BODY_FRAME
) -> tuple[Transform, Transform]:
    """map -> world (NED) and body (FRD) -> FLU body, for ``/tf_static``."""
    return (
        Transform(stamp_ns, MAP_FRAME, world_frame, (0.0, 0.0, 0.0), Q_MAP_NED),
        Transform(stamp_ns, body_frame, FLU_BODY_FRAME, (0.0, 0.0, 0.0), Q_FRD_FLU),
    )


def body_transform(state: VehicleState) -> Transform:
    """The body frame in the world frame at ``state``: NED position, body->NED quaternion."""
    x, y, z, qw, qx, qy, qz = state.eta.tolist()
    return Transform(
        state.stamp_ns, state.frame_id, state.child_frame_id, (x, y, z), (qx, qy, qz, qw)
    )


_U32: Final = struct.Struct("<I")
_TIME: Final = struct.Struct("<iI")
_ODOM_POSE: Final = struct.Struct(
    f"<{ODOMETRY.floats['pose.pose.orientation'].stop - ODOMETRY.floats.at('pose.pose.position')}d"
)
"""position x y z, orientation x y z w: adjacent in the Odometry layout."""
_POSITION: Final = ODOMETRY.floats.at("pose.pose.position")


@lru_cache(maxsize=16)
def _tf_layout(frame: bytes, child: bytes) -> struct.Struct:
    """One TFMessage holding one transform between these frames (raw bytes with their NUL):
    encapsulation header, count 1, stamp, the two strings, padding to 8, seven float64."""
    fmt = ["<4sIiII", f"{len(frame)}s"]
    off = 4 + 4 + 8 + 4 + len(frame)
    pad = -off % 4
    fmt.append(f"{pad}xI{len(child)}s")
    off += pad + 4 + len(child)
    fmt.append(f"{-(off - 4) % 8}x7d")
    return struct.Struct("".join(fmt))


def tf_from_odometry(data: bytes) -> tuple[int, bytes] | None:
    """(stamp ns, TFMessage payload) of a nav_msgs/Odometry payload, read without decoding it.

    The recorder's fast path for ``/tf``: the pose is read where the Odometry layout puts it
    and packed into a precompiled TFMessage layout, the same bytes :func:`encode_tf_message`
    gives for :func:`body_transform` of the decoded state. None for a payload that is not a
    well-formed little-endian Odometry with a valid stamp and a finite pose.
    """
    n = len(data)
    if n < STRINGS_AT + 8 or data[:HEADER_SIZE] != ENCAPSULATION_HEADER:
        return None
    sec, nanosec = _TIME.unpack_from(data, STAMP_AT)
    if sec < 0 or nanosec >= 1_000_000_000:
        return None
    off = STRINGS_AT
    raws = []
    for _ in range(len(ODOMETRY.strings)):
        off += -off % 4
        if off + 4 > n:
            return None
        (size,) = _U32.unpack_from(data, off)
        off += 4
        raw = data[off : off + size]
        if size == 0 or len(raw) != size or raw[-1] != 0 or 0 in raw[:-1]:
            return None
        raws.append(raw)
        off += size
    off += -(off - HEADER_SIZE) % 8
    if n != off + 8 * ODOMETRY.floats.size:
        return None
    x, y, z, qx, qy, qz, qw = _ODOM_POSE.unpack_from(data, off + 8 * _POSITION)
    total = x + y + z + qx + qy + qz + qw
    if total - total != 0.0:  # inf or nan somewhere (or an overflow: rejected alike)
        return None
    try:
        raws[0].decode("utf-8")
        raws[1].decode("utf-8")
    except UnicodeDecodeError:
        return None
    stamp = sec * 1_000_000_000 + nanosec
    layout = _tf_layout(raws[0], raws[1])
    payload = layout.pack(
        b"\x00\x01\x00\x00",
        1,
        sec,
        nanosec,
        len(raws[0]),
        raws[0],
        len(raws[1]),
        raws[1],
        x,
        y,
        z,
        qx,
        qy,
        qz,
        qw,
    )
    return stamp, payload
