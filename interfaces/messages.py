"""The domain messages every dp-hil process exchanges, each a ROS 2 message in CDR.

| class | ROS 2 type | key (see interfaces.keys) |
|---|---|---|
| VehicleState | nav_msgs/msg/Odometry | {ns}/state |
| Wrench | geometry_msgs/msg/WrenchStamped | {ns}/wrench |
| Setpoint | geometry_msgs/msg/PoseStamped | {ns}/setpoint |
| ControllerStatus | dp_hil_msgs/msg/ControllerStatus | {ns}/controller/status |
| ThrusterCommand | dp_hil_msgs/msg/ThrusterCommand | {ns}/thrusters |
| BridgeStatus | dp_hil_msgs/msg/BridgeStatus | {ns}/bridge/status |
| ControllerInput | dp_hil_msgs/msg/ControllerInput | {ns}/controller/input |

Each is a frozen, slotted dataclass with keyword-only fields, validated on construction (ValueError
naming the field), with ``to_bytes()`` and ``from_bytes(data)``; ``from_bytes`` raises
:class:`interfaces.errors.EncodingError` with a :class:`interfaces.errors.RejectReason`. The class
variables ``ros_type`` and ``schema_text`` are the MCAP schema name and its ``ros2msg`` text (the
top-level definition, then each dependency after a line of 80 '=' and ``MSG: pkg/Type``, as
rosbag2 writes it). Arrays are float64, read-only and owned by the message; equality compares
values (messages are not hashable).

Conventions: eta = [x, y, z, qw, qx, qy, qz] (NED position m; body->NED unit quaternion scalar
first); on the wire the quaternion is ROS order x, y, z, w. nu = [u, v, w, p, q, r] and
tau = [X, Y, Z, K, M, N] are body frame (m/s, rad/s; N, N m). Stamps are integer ns >= 0.

RejectCounter and RejectReason (from interfaces.errors) and the schema texts (from
interfaces.schemas) are re-exported. The field checks on construction are interfaces.validation's,
the float64 layouts of the hot messages interfaces.layouts'.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Final, Self, cast

import numpy as np

from interfaces.arrays import Vec, Vec6
from interfaces.cdr import (
    MAX_STAMP_NS,
    CdrReader,
    CdrWriter,
    FlatCodec,
    block_struct,
    check_bools,
    check_finite,
)
from interfaces.errors import EncodingError, RejectCounter, RejectReason
from interfaces.layouts import BODY_FRAME, ODOMETRY, WORLD_FRAME, WRENCH
from interfaces.schemas import (
    BRIDGE_STATUS_MSG,
    BRIDGE_STATUS_SCHEMA,
    CLOCK_SCHEMA,
    CONTROLLER_INPUT_MSG,
    CONTROLLER_INPUT_SCHEMA,
    CONTROLLER_STATUS_MSG,
    CONTROLLER_STATUS_SCHEMA,
    LIVELINESS_EVENT_MSG,
    LIVELINESS_EVENT_SCHEMA,
    MSG_PACKAGE,
    ODOMETRY_SCHEMA,
    POSE_STAMPED_SCHEMA,
    RAW_SAMPLE_MSG,
    RAW_SAMPLE_SCHEMA,
    THRUSTER_COMMAND_MSG,
    THRUSTER_COMMAND_SCHEMA,
    WRENCH_STAMPED_SCHEMA,
)
from interfaces.validation import QUAT_NORM_TOLERANCE
from interfaces.validation import UNIT_EPS as _UNIT_EPS
from interfaces.validation import array as _array
from interfaces.validation import finite as _finite
from interfaces.validation import flag as _flag
from interfaces.validation import flags as _flags
from interfaces.validation import frame as _frame
from interfaces.validation import integer as _integer
from interfaces.validation import pose7 as _pose7
from interfaces.validation import read_only as _read_only
from interfaces.validation import sequence as _sequence
from interfaces.validation import stamp as _stamp
from interfaces.validation import uint32 as _uint32
from interfaces.validation import uint64 as _uint64
from interfaces.validation import vector as _vector

__all__ = [
    "BODY_FRAME",
    "BRIDGE_STATUS_MSG",
    "BRIDGE_STATUS_SCHEMA",
    "CLOCK_SCHEMA",
    "CONTROLLER_INPUT_MSG",
    "CONTROLLER_INPUT_SCHEMA",
    "CONTROLLER_STATUS_MSG",
    "CONTROLLER_STATUS_SCHEMA",
    "LIVELINESS_EVENT_MSG",
    "LIVELINESS_EVENT_SCHEMA",
    "MESSAGE_TYPES",
    "MSG_PACKAGE",
    "ODOMETRY_SCHEMA",
    "POSE_STAMPED_SCHEMA",
    "RAW_SAMPLE_MSG",
    "RAW_SAMPLE_SCHEMA",
    "THRUSTER_COMMAND_MSG",
    "THRUSTER_COMMAND_SCHEMA",
    "WORLD_FRAME",
    "WRENCH_STAMPED_SCHEMA",
    "BridgeStatus",
    "ControllerInput",
    "ControllerStatus",
    "Message",
    "RejectCounter",
    "RejectReason",
    "Setpoint",
    "ThrusterCommand",
    "VehicleState",
    "Wrench",
    "message_type",
    "pack_state",
    "pack_status",
    "pack_wrench",
    "unpack_state",
    "unpack_wrench",
]


# --- wire helpers -----------------------------------------------------------------------------

_ZERO36: Final = _read_only(np.zeros(36))
_ZERO36_LIST: Final = [0.0] * 36


def _zero_covariance() -> Vec:
    return _ZERO36  # shared, read-only


def _covariance(values: tuple[float, ...]) -> Vec:
    return _array(values) if any(values) else _ZERO36


def _raw(s: str) -> bytes:
    """Wire bytes of an already validated string."""
    return s.encode("utf-8") + b"\x00"


# --- decoding helpers (EncodingError with a reason) --------------------------------------------


def _wire_quaternion(
    x: float, y: float, z: float, w: float, type_name: str, field_name: str
) -> tuple[float, float, float, float]:
    """Scalar-first (w, x, y, z) of a wire quaternion, normalised as in _pose7."""
    n2 = x * x + y * y + z * z + w * w
    if abs(n2 - 1.0) <= _UNIT_EPS:
        return w, x, y, z
    n = math.sqrt(n2)
    if abs(n - 1.0) > QUAT_NORM_TOLERANCE:
        msg = (
            f"{type_name}: {field_name}: expected a unit quaternion (norm within "
            f"{QUAT_NORM_TOLERANCE} of 1), got norm {n:.6g} from (x, y, z, w) = "
            f"({x}, {y}, {z}, {w})"
        )
        raise EncodingError(msg, reason=RejectReason.BAD_QUATERNION)
    return w / n, x / n, y / n, z / n


def _float_names(prefix: str, names: str) -> tuple[str, ...]:
    return tuple(f"{prefix}.{n}" for n in names.split())


def _indexed(name: str, n: int) -> tuple[str, ...]:
    return tuple(f"{name}[{i}]" for i in range(n))


_ODOMETRY_CODEC: Final = FlatCodec(ODOMETRY.type_name, ODOMETRY.strings,
                                   ODOMETRY.floats.wire_names())  # fmt: skip
_WRENCH_CODEC: Final = FlatCodec(WRENCH.type_name, WRENCH.strings, WRENCH.floats.wire_names())
# Where VehicleState finds its fields among the Odometry float64 values (interfaces.layouts).
_POSITION: Final = ODOMETRY.floats.at("pose.pose.position")
_ORIENTATION: Final = ODOMETRY.floats.at("pose.pose.orientation")
_POSE_COV: Final = ODOMETRY.floats["pose.covariance"]
_TWIST: Final = slice(ODOMETRY.floats.at("twist.twist.linear"),
                      ODOMETRY.floats["twist.twist.angular"].stop)  # fmt: skip
_TWIST_COV: Final = ODOMETRY.floats["twist.covariance"]
_POSE_CODEC: Final = FlatCodec(
    "geometry_msgs/msg/PoseStamped",
    ("header.frame_id",),
    _float_names("pose.position", "x y z") + _float_names("pose.orientation", "x y z w"),
)


# --- messages ----------------------------------------------------------------------------------


class Message:
    """Base of the dp-hil messages: value equality, the strict ``from_bytes`` entry point."""

    __slots__ = ()

    ros_type: ClassVar[str]
    """ROS 2 type and MCAP schema name, e.g. ``nav_msgs/msg/Odometry``."""
    schema_text: ClassVar[str]
    """Full ``ros2msg`` schema text for MCAP (schema encoding ``ros2msg``, messages ``cdr``)."""

    __hash__ = None  # type: ignore[assignment]  # holds arrays; equality is by value

    def to_bytes(self) -> bytes:
        """The CDR payload (header ``00 01 00 00``, no trailing padding)."""
        raise NotImplementedError

    @classmethod
    def _decode(cls, data: bytes) -> Self:
        raise NotImplementedError

    @classmethod
    def from_bytes(cls, data: bytes | bytearray | memoryview) -> Self:
        """Decode a CDR payload strictly.

        Raises:
            EncodingError: with ``reason`` TRUNCATED, TOO_LONG, BAD_PADDING, BAD_HEADER,
                WRONG_TYPE (the bytes are a valid message of another dp-hil type), BAD_STRING,
                NON_FINITE, BAD_QUATERNION or BAD_VALUE, and a message naming the type and field.
        """
        if type(data) is not bytes:
            data = bytes(data)
        try:
            return cls._decode(data)
        except EncodingError as err:
            if err.reason is RejectReason.BAD_HEADER:
                raise
            other = _identify(data, exclude=cls)
            if other is None:
                raise
            as_this = str(err).removeprefix(f"{cls.ros_type}: ")
            msg = (
                f"{cls.ros_type}: wrong type: expected a {cls.ros_type} payload, got {len(data)} "
                f"bytes that decode as a valid {other.ros_type} (read as {cls.ros_type}: "
                f"{as_this})"
            )
            raise EncodingError(msg, reason=RejectReason.WRONG_TYPE) from err

    @classmethod
    def _trusted(cls, *values: Any) -> Self:
        """An instance from checked, owned, read-only values in field order (decoders' path)."""
        obj = object.__new__(cls)
        # The slots' own descriptors: the cheapest way past the frozen __setattr__.
        for set_slot, value in zip(_SLOT_SETTERS[cls], values, strict=True):
            set_slot(obj, value)
        return obj

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        for f in fields(self):  # type: ignore[arg-type]
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray):
                if not np.array_equal(a, b):
                    return False
            elif a != b:
                return False
        return True


def _identify(data: bytes, exclude: type[Message]) -> type[Message] | None:
    """The other message type ``data`` decodes as, completely and validly, if any."""
    for cls in MESSAGE_TYPES:
        if cls is exclude:
            continue
        try:
            cls._decode(data)
        except EncodingError:
            continue
        return cls
    return None


def _set_reject_lists(obj: Any, p: str) -> None:
    """Check and store the parallel reject_reasons / reject_counts fields of a status message."""
    reasons = tuple(obj.reject_reasons)
    counts = tuple(obj.reject_counts)
    if len(reasons) != len(counts):
        msg = (
            f"{p}reject_counts: expected as many counts as reject_reasons "
            f"({len(reasons)}), got {len(counts)}"
        )
        raise ValueError(msg)
    _set(obj, "reject_reasons", tuple(str(_frame(r, f"{p}reject_reasons")) for r in reasons))
    checked = tuple(_uint64(c, f"{p}reject_counts[{i}]") for i, c in enumerate(counts))
    _set(obj, "reject_counts", checked)


def _set(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class VehicleState(Message):
    """The vehicle's pose and velocity at one instant, as ``nav_msgs/msg/Odometry``.

    Attributes:
        stamp_ns: time of the state, ns (>= 0); header.stamp.
        eta: (7,) [x, y, z, qw, qx, qy, qz]: NED position, m, and the body->NED unit quaternion
            scalar first (normalised on construction; norm must be within QUAT_NORM_TOLERANCE).
        nu: (6,) [u, v, w, p, q, r], body frame, m/s and rad/s; twist.twist.
        frame_id: header.frame_id, the NED world frame.
        child_frame_id: the body frame (x forward, y starboard, z down).
        pose_covariance: (36,) row-major 6x6, ROS convention; zeros unless carried through.
        twist_covariance: (36,) row-major 6x6, ROS convention; zeros unless carried through.
    """

    ros_type: ClassVar[str] = "nav_msgs/msg/Odometry"
    schema_text: ClassVar[str] = ODOMETRY_SCHEMA

    stamp_ns: int
    eta: Vec
    nu: Vec6
    frame_id: str = WORLD_FRAME
    child_frame_id: str = BODY_FRAME
    pose_covariance: Vec = field(default_factory=_zero_covariance)
    twist_covariance: Vec = field(default_factory=_zero_covariance)

    def __post_init__(self) -> None:
        _set(self, "stamp_ns", _stamp(self.stamp_ns, "VehicleState.stamp_ns"))
        _set(self, "eta", _pose7(self.eta, "VehicleState.eta"))
        _set(self, "nu", _vector(self.nu, 6, "VehicleState.nu"))
        _set(self, "frame_id", _frame(self.frame_id, "VehicleState.frame_id"))
        _set(self, "child_frame_id", _frame(self.child_frame_id, "VehicleState.child_frame_id"))
        for name in ("pose_covariance", "twist_covariance"):
            value = getattr(self, name)
            if value is not _ZERO36:
                _set(self, name, _vector(value, 36, f"VehicleState.{name}"))

    def to_bytes(self) -> bytes:
        """nav_msgs/msg/Odometry in CDR."""
        e = self.eta.tolist()
        pc = _ZERO36_LIST if self.pose_covariance is _ZERO36 else self.pose_covariance.tolist()
        tc = _ZERO36_LIST if self.twist_covariance is _ZERO36 else self.twist_covariance.tolist()
        values = [e[0], e[1], e[2], e[4], e[5], e[6], e[3], *pc, *self.nu.tolist(), *tc]
        strings = (_raw(self.frame_id), _raw(self.child_frame_id))
        return _ODOMETRY_CODEC.encode(self.stamp_ns, strings, values)

    @classmethod
    def _decode(cls, data: bytes) -> Self:
        stamp_ns, (frame_id, child_frame_id), v = _ODOMETRY_CODEC.decode(data)
        p, o = _POSITION, _ORIENTATION
        w, x, y, z = _wire_quaternion(v[o], v[o + 1], v[o + 2], v[o + 3], cls.ros_type,
                                      "pose.pose.orientation")  # fmt: skip
        return cls._trusted(
            stamp_ns,
            _array((v[p], v[p + 1], v[p + 2], w, x, y, z)),  # eta
            _array(v[_TWIST]),  # nu
            frame_id,
            child_frame_id,
            _covariance(v[_POSE_COV]),
            _covariance(v[_TWIST_COV]),
        )


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class Wrench(Message):
    """The controller's commanded wrench, as ``geometry_msgs/msg/WrenchStamped``.

    Attributes:
        stamp_ns: the stamp of the VehicleState it answers, ns (>= 0); header.stamp.
        tau: (6,) [X, Y, Z, K, M, N], body frame, N and N m; wrench.force and wrench.torque.
        frame_id: header.frame_id, the body frame.
    """

    ros_type: ClassVar[str] = "geometry_msgs/msg/WrenchStamped"
    schema_text: ClassVar[str] = WRENCH_STAMPED_SCHEMA

    stamp_ns: int
    tau: Vec6
    frame_id: str = BODY_FRAME

    def __post_init__(self) -> None:
        _set(self, "stamp_ns", _stamp(self.stamp_ns, "Wrench.stamp_ns"))
        _set(self, "tau", _vector(self.tau, 6, "Wrench.tau"))
        _set(self, "frame_id", _frame(self.frame_id, "Wrench.frame_id"))

    def to_bytes(self) -> bytes:
        """geometry_msgs/msg/WrenchStamped in CDR."""
        return _WRENCH_CODEC.encode(self.stamp_ns, (_raw(self.frame_id),), self.tau.tolist())

    @classmethod
    def _decode(cls, data: bytes) -> Self:
        stamp_ns, (frame_id,), v = _WRENCH_CODEC.decode(data)
        return cls._trusted(stamp_ns, _array(v), frame_id)


# --- the services' hot path: plain values in and out, no message object -------------------------

_ODOMETRY_FIXED: Final = _ODOMETRY_CODEC.fixed(ODOMETRY.default_strings,
                                              zeros=ODOMETRY.zero_index_runs())  # fmt: skip
_WRENCH_FIXED: Final = _WRENCH_CODEC.fixed(WRENCH.default_strings)


def pack_state(stamp_ns: int, eta: Sequence[float], nu: Sequence[float]) -> bytes:
    """``VehicleState(stamp_ns=stamp_ns, eta=eta, nu=nu).to_bytes()``, byte for byte, faster.

    eta (7 floats, NED m and a unit quaternion scalar first) and nu (6 floats, body m/s, rad/s)
    with the default frames and zero covariances. Anything the one-call path cannot take (a
    quaternion needing normalisation, non-finite values, a bad stamp) goes through VehicleState,
    which normalises or raises ValueError naming the field.
    """
    if type(stamp_ns) is int and 0 <= stamp_ns <= MAX_STAMP_NS and len(eta) == 7 and len(nu) == 6:
        x, y, z, w, qx, qy, qz = eta
        u, v, wz, p, q, r = nu
        total = x + y + z + u + v + wz + p + q + r
        if total - total == 0.0 and abs(w * w + qx * qx + qy * qy + qz * qz - 1.0) <= _UNIT_EPS:
            return _ODOMETRY_FIXED.pack(stamp_ns, (x, y, z, qx, qy, qz, w, u, v, wz, p, q, r))
    # the constructor takes any sequence of numbers and converts (or refuses) it
    return VehicleState(stamp_ns=stamp_ns, eta=cast(Vec, eta), nu=cast(Vec6, nu)).to_bytes()


def unpack_state(data: bytes) -> tuple[int, list[float], list[float]]:
    """(stamp_ns, eta, nu) of an Odometry payload as plain floats, checked as
    ``VehicleState.from_bytes`` checks it (the same EncodingError on a bad payload); the
    covariances are checked but not returned. One ``struct`` call when the frames are the
    default ones and the covariances zero (what plant-service sends)."""
    fast = _ODOMETRY_FIXED.unpack(data)
    if fast is None:
        st = VehicleState.from_bytes(data)
        return st.stamp_ns, st.eta.tolist(), st.nu.tolist()
    stamp_ns, v = fast  # without the covariances (zero)
    w, x, y, z = _wire_quaternion(v[3], v[4], v[5], v[6], VehicleState.ros_type,
                                  "pose.pose.orientation")  # fmt: skip
    return stamp_ns, [v[0], v[1], v[2], w, x, y, z], list(v[7:13])


def pack_wrench(stamp_ns: int, tau: Sequence[float]) -> bytes:
    """``Wrench(stamp_ns=stamp_ns, tau=tau).to_bytes()``, byte for byte, faster (ValueError
    naming the field for a bad stamp or a non-finite tau)."""
    if type(stamp_ns) is int and 0 <= stamp_ns <= MAX_STAMP_NS and len(tau) == 6:
        total = sum(tau)
        if total - total == 0.0:
            return _WRENCH_FIXED.pack(stamp_ns, tau)
    return Wrench(stamp_ns=stamp_ns, tau=cast(Vec6, tau)).to_bytes()  # converted (or refused) there


def pack_status(
    stamp_ns: int,
    floats: list[float],
    flags: list[bool],
    counts: tuple[int, int, int],
    reject_reasons: tuple[str, ...],
    reject_counts: tuple[int, ...],
    has_setpoint: bool,
) -> bytes:
    """``ControllerStatus(...).to_bytes()`` of these fields, byte for byte, without building
    the message (dp-service's status after a step, from values it made itself).

    floats: z1 (6), z2 (6), lyapunov_v, eta_e, theta_hat (12), tau_d_hat (6),
    tau_unsaturated (6); flags: saturated (6), projected, adaptation_frozen (6), singular;
    counts: compute_time_ns, steps, rejected_total. Anything the encoder cannot take as it
    is (a non-finite float, a bad stamp or count) goes through ``ControllerStatus``, which
    raises ValueError naming the field.
    """
    total = sum(floats)
    if (len(floats) == 38 and len(flags) == 14 and total - total == 0.0 and type(stamp_ns) is int
            and 0 <= stamp_ns <= MAX_STAMP_NS and all(0 <= c < 2**64 for c in counts)):  # fmt: skip
        return _status_bytes(stamp_ns, floats, flags, counts, reject_reasons, reject_counts,
                             has_setpoint, "")  # fmt: skip
    f = floats
    # the constructor takes any sequence of numbers and converts (or refuses) it
    return ControllerStatus(
        stamp_ns=stamp_ns, z1=cast(Vec6, f[0:6]), z2=cast(Vec6, f[6:12]), lyapunov_v=f[12],
        eta_e=f[13], theta_hat=cast(Vec, f[14:26]), tau_d_hat=cast(Vec6, f[26:32]),
        tau_unsaturated=cast(Vec6, f[32:38]), saturated=tuple(flags[0:6]), projected=flags[6],
        adaptation_frozen=tuple(flags[7:13]), singular=flags[13], compute_time_ns=counts[0],
        steps=counts[1], rejected_total=counts[2], reject_reasons=reject_reasons,
        reject_counts=reject_counts, has_setpoint=has_setpoint,
    ).to_bytes()  # fmt: skip


def _status_bytes(stamp_ns: int, floats: list[float], flags: list[bool], counts: Sequence[int],
                  reject_reasons: Sequence[str], reject_counts: Sequence[int], has_setpoint: bool,
                  frame_id: str) -> bytes:  # fmt: skip
    w = CdrWriter()
    w.header(stamp_ns, _raw(frame_id))
    w.block(_STATUS_BLOCK, [*floats, *flags, *counts])
    w.string_sequence([_raw(r) for r in reject_reasons])
    w.uint64_sequence(list(reject_counts))
    w.boolean(has_setpoint)
    return w.to_bytes()


def unpack_wrench(data: bytes) -> tuple[int, tuple[float, ...]]:
    """(stamp_ns, tau) of a WrenchStamped payload, checked as ``Wrench.from_bytes`` checks it."""
    fast = _WRENCH_FIXED.unpack(data)
    if fast is None:
        w = Wrench.from_bytes(data)
        return w.stamp_ns, tuple(w.tau.tolist())
    return fast


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class Setpoint(Message):
    """The desired pose, as ``geometry_msgs/msg/PoseStamped``.

    Attributes:
        stamp_ns: when it was issued, ns (>= 0); header.stamp.
        eta_d: (7,) [x, y, z, qw, qx, qy, qz] like VehicleState.eta: NED position, m, and the
            desired body->NED unit quaternion scalar first (normalised on construction).
        frame_id: header.frame_id, the NED world frame; decoding refuses a setpoint in any other
            frame (BAD_VALUE).
    """

    ros_type: ClassVar[str] = "geometry_msgs/msg/PoseStamped"
    schema_text: ClassVar[str] = POSE_STAMPED_SCHEMA

    stamp_ns: int
    eta_d: Vec
    frame_id: str = WORLD_FRAME

    def __post_init__(self) -> None:
        _set(self, "stamp_ns", _stamp(self.stamp_ns, "Setpoint.stamp_ns"))
        _set(self, "eta_d", _pose7(self.eta_d, "Setpoint.eta_d"))
        _set(self, "frame_id", _frame(self.frame_id, "Setpoint.frame_id"))

    def to_bytes(self) -> bytes:
        """geometry_msgs/msg/PoseStamped in CDR."""
        e = self.eta_d.tolist()
        values = [e[0], e[1], e[2], e[4], e[5], e[6], e[3]]
        return _POSE_CODEC.encode(self.stamp_ns, (_raw(self.frame_id),), values)

    @classmethod
    def _decode(cls, data: bytes) -> Self:
        stamp_ns, (frame_id,), v = _POSE_CODEC.decode(data)
        if frame_id != WORLD_FRAME:  # a pose in another frame would be flown as if NED
            msg = (f"{cls.ros_type}: header.frame_id: expected {WORLD_FRAME!r} (a setpoint is a "
                   f"NED pose), got {frame_id!r}")  # fmt: skip
            raise EncodingError(msg, reason=RejectReason.BAD_VALUE)
        w, x, y, z = _wire_quaternion(v[3], v[4], v[5], v[6], cls.ros_type, "pose.orientation")
        return cls._trusted(stamp_ns, _array((v[0], v[1], v[2], w, x, y, z)), frame_id)


_NO_FLAGS6: Final = (False,) * 6

# Everything from z1 to rejected_total is fixed-size: one struct for 55 fields.
_STATUS_BLOCK: Final = block_struct(("d", 38), ("B", 14), ("Q", 3))
_STATUS_FLOAT_NAMES: Final = (
    _indexed("z1", 6)
    + _indexed("z2", 6)
    + ("lyapunov_v", "eta_e")
    + _indexed("theta_hat", 12)
    + _indexed("tau_d_hat", 6)
    + _indexed("tau_unsaturated", 6)
)
_STATUS_BOOL_NAMES: Final = (
    *_indexed("saturated", 6),
    "projected",
    *_indexed("adaptation_frozen", 6),
    "singular",
)


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class ControllerStatus(Message):
    """The internals of one controller step, as ``dp_hil_msgs/msg/ControllerStatus``.

    See interfaces/dp_hil_msgs/msg/ControllerStatus.msg (CONTROLLER_STATUS_MSG) for each field,
    unit and frame. Arrays: z1, z2, tau_d_hat, tau_unsaturated (6,); theta_hat (12,);
    saturated, adaptation_frozen 6 bools. reject_reasons and reject_counts are parallel (same
    length), e.g. from RejectCounter.as_lists().
    """

    ros_type: ClassVar[str] = "dp_hil_msgs/msg/ControllerStatus"
    schema_text: ClassVar[str] = CONTROLLER_STATUS_SCHEMA
    version: ClassVar[int] = 1
    """The definition's VERSION constant."""

    stamp_ns: int
    z1: Vec6
    z2: Vec6
    lyapunov_v: float
    eta_e: float
    theta_hat: Vec
    tau_d_hat: Vec6
    tau_unsaturated: Vec6
    saturated: tuple[bool, ...] = _NO_FLAGS6
    projected: bool = False
    adaptation_frozen: tuple[bool, ...] = _NO_FLAGS6
    singular: bool = False
    compute_time_ns: int = 0
    steps: int = 0
    rejected_total: int = 0
    reject_reasons: tuple[str, ...] = ()
    reject_counts: tuple[int, ...] = ()
    has_setpoint: bool = False
    frame_id: str = ""

    def __post_init__(self) -> None:
        p = "ControllerStatus."
        _set(self, "stamp_ns", _stamp(self.stamp_ns, p + "stamp_ns"))
        for name in ("z1", "z2", "tau_d_hat", "tau_unsaturated"):
            _set(self, name, _vector(getattr(self, name), 6, p + name))
        _set(self, "theta_hat", _vector(self.theta_hat, 12, p + "theta_hat"))
        for name in ("lyapunov_v", "eta_e"):
            _set(self, name, _finite(getattr(self, name), p + name))
        for name in ("saturated", "adaptation_frozen"):
            _set(self, name, _flags(getattr(self, name), 6, p + name))
        for name in ("projected", "singular", "has_setpoint"):
            _set(self, name, _flag(getattr(self, name), p + name))
        for name in ("compute_time_ns", "steps", "rejected_total"):
            _set(self, name, _uint64(getattr(self, name), p + name))
        _set_reject_lists(self, p)
        _set(self, "frame_id", _frame(self.frame_id, p + "frame_id"))

    def to_bytes(self) -> bytes:
        """dp_hil_msgs/msg/ControllerStatus in CDR."""
        floats = [*self.z1.tolist(), *self.z2.tolist(), self.lyapunov_v, self.eta_e,
                  *self.theta_hat.tolist(), *self.tau_d_hat.tolist(),
                  *self.tau_unsaturated.tolist()]  # fmt: skip
        flags = [*self.saturated, self.projected, *self.adaptation_frozen, self.singular]
        return _status_bytes(self.stamp_ns, floats, flags,
                             (self.compute_time_ns, self.steps, self.rejected_total),
                             self.reject_reasons, self.reject_counts, self.has_setpoint,
                             self.frame_id)  # fmt: skip

    @classmethod
    def _decode(cls, data: bytes) -> Self:
        r = CdrReader(data, cls.ros_type)
        stamp_ns, frame_id = r.header()
        v = r.block(_STATUS_BLOCK, "z1 .. rejected_total")
        reasons = r.string_sequence("reject_reasons")
        counts = r.uint64_sequence("reject_counts")
        has_setpoint = r.boolean("has_setpoint")
        r.finish()
        floats, flags = v[:38], v[38:52]
        total = sum(floats)
        if total - total != 0.0:
            check_finite(floats, _STATUS_FLOAT_NAMES, cls.ros_type)
        if max(flags) > 1:
            check_bools(flags, _STATUS_BOOL_NAMES, cls.ros_type)
        if len(reasons) != len(counts):
            msg = (
                f"{cls.ros_type}: reject_counts: expected as many counts as reject_reasons "
                f"({len(reasons)}), got {len(counts)}"
            )
            raise EncodingError(msg, reason=RejectReason.BAD_VALUE)
        b = [x == 1 for x in flags]
        return cls._trusted(
            stamp_ns,
            _array(floats[0:6]),  # z1
            _array(floats[6:12]),  # z2
            floats[12],  # lyapunov_v
            floats[13],  # eta_e
            _array(floats[14:26]),  # theta_hat
            _array(floats[26:32]),  # tau_d_hat
            _array(floats[32:38]),  # tau_unsaturated
            tuple(b[0:6]),  # saturated
            b[6],  # projected
            tuple(b[7:13]),  # adaptation_frozen
            b[13],  # singular
            v[52],  # compute_time_ns
            v[53],  # steps
            v[54],  # rejected_total
            reasons,
            counts,
            has_setpoint,
            frame_id,
        )


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class ThrusterCommand(Message):
    """What the bridge made of one wrench, as ``dp_hil_msgs/msg/ThrusterCommand``.

    Attributes:
        stamp_ns: the stamp of the Wrench it realises, ns (>= 0); header.stamp.
        force: (n,) per thruster along its direction e_i, N, vehicle-file order.
        pwm: (n,) ESC pulse width per thruster, us.
        tau_requested: (6,) the wrench asked for, body frame, N and N m.
        tau_achieved: (6,) B_config @ force, body frame, N and N m.
        saturated: n bools: that thruster's force was clipped to its limits.
        dry_run: computed and published only; nothing was sent to the autopilot.
        frame_id: header.frame_id, the body frame.
    """

    ros_type: ClassVar[str] = "dp_hil_msgs/msg/ThrusterCommand"
    schema_text: ClassVar[str] = THRUSTER_COMMAND_SCHEMA
    version: ClassVar[int] = 1
    """The definition's VERSION constant."""

    stamp_ns: int
    force: Vec
    pwm: Vec
    tau_requested: Vec6
    tau_achieved: Vec6
    saturated: tuple[bool, ...]
    dry_run: bool = False
    frame_id: str = BODY_FRAME

    def __post_init__(self) -> None:
        p = "ThrusterCommand."
        _set(self, "stamp_ns", _stamp(self.stamp_ns, p + "stamp_ns"))
        force = _sequence(self.force, p + "force")
        _set(self, "force", force)
        n = force.shape[0]
        _set(self, "pwm", _vector(self.pwm, n, p + "pwm (one per force)"))
        _set(self, "tau_requested", _vector(self.tau_requested, 6, p + "tau_requested"))
        _set(self, "tau_achieved", _vector(self.tau_achieved, 6, p + "tau_achieved"))
        _set(self, "saturated", _flags(self.saturated, n, p + "saturated (one per force)"))
        _set(self, "dry_run", _flag(self.dry_run, p + "dry_run"))
        _set(self, "frame_id", _frame(self.frame_id, p + "frame_id"))

    def to_bytes(self) -> bytes:
        """dp_hil_msgs/msg/ThrusterCommand in CDR."""
        w = CdrWriter()
        w.header(self.stamp_ns, _raw(self.frame_id))
        w.float64_sequence(self.force.tolist())
        w.float64_sequence(self.pwm.tolist())
        w.float64_array(self.tau_requested.tolist())
        w.float64_array(self.tau_achieved.tolist())
        w.boolean_sequence(self.saturated)
        w.boolean(self.dry_run)
        return w.to_bytes()

    @classmethod
    def _decode(cls, data: bytes) -> Self:
        r = CdrReader(data, cls.ros_type)
        stamp_ns, frame_id = r.header()
        force = r.float64_sequence("force")
        pwm = r.float64_sequence("pwm")
        tau_requested = r.float64_array(6, "tau_requested")
        tau_achieved = r.float64_array(6, "tau_achieved")
        saturated = r.boolean_sequence("saturated")
        dry_run = r.boolean("dry_run")
        r.finish()
        for name, n in (("pwm", len(pwm)), ("saturated", len(saturated))):
            if n != len(force):
                msg = (
                    f"{cls.ros_type}: {name}: expected one per thruster ({len(force)}, as "
                    f"force), got {n}"
                )
                raise EncodingError(msg, reason=RejectReason.BAD_VALUE)
        return cls._trusted(
            stamp_ns,
            _array(force),
            _array(pwm),
            _array(tau_requested),
            _array(tau_achieved),
            saturated,
            dry_run,
            frame_id,
        )


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class BridgeStatus(Message):
    """The MAVLink bridge's link and output state, as ``dp_hil_msgs/msg/BridgeStatus``.

    See interfaces/dp_hil_msgs/msg/BridgeStatus.msg (BRIDGE_STATUS_MSG) for each field's meaning.
    reject_reasons and reject_counts are parallel, e.g. from RejectCounter.as_lists().
    """

    ros_type: ClassVar[str] = "dp_hil_msgs/msg/BridgeStatus"
    schema_text: ClassVar[str] = BRIDGE_STATUS_SCHEMA
    version: ClassVar[int] = 1
    """The definition's VERSION constant."""

    stamp_ns: int
    link: str
    output: str
    reason: str = ""
    vehicle_system: int = 0
    armed: bool = False
    custom_mode: int = 0
    mode_ok: bool = False
    dry_run: bool = False
    heartbeat_age: float = -1.0
    wrench_age: float = -1.0
    commands_sent: int = 0
    states_published: int = 0
    rejected_total: int = 0
    reject_reasons: tuple[str, ...] = ()
    reject_counts: tuple[int, ...] = ()
    frame_id: str = ""

    def __post_init__(self) -> None:
        p = "BridgeStatus."
        _set(self, "stamp_ns", _stamp(self.stamp_ns, p + "stamp_ns"))
        for name in ("link", "output", "reason", "frame_id"):
            _set(self, name, _frame(getattr(self, name), p + name))
        for name in ("vehicle_system", "custom_mode"):
            _set(self, name, _uint32(getattr(self, name), p + name))
        for name in ("armed", "mode_ok", "dry_run"):
            _set(self, name, _flag(getattr(self, name), p + name))
        for name in ("heartbeat_age", "wrench_age"):
            _set(self, name, _finite(getattr(self, name), p + name))
        for name in ("commands_sent", "states_published", "rejected_total"):
            _set(self, name, _uint64(getattr(self, name), p + name))
        _set_reject_lists(self, p)

    def to_bytes(self) -> bytes:
        """dp_hil_msgs/msg/BridgeStatus in CDR."""
        w = CdrWriter()
        w.header(self.stamp_ns, _raw(self.frame_id))
        w.string(_raw(self.link))
        w.string(_raw(self.output))
        w.string(_raw(self.reason))
        w.uint32(self.vehicle_system)
        w.boolean(self.armed)
        w.uint32(self.custom_mode)
        w.boolean(self.mode_ok)
        w.boolean(self.dry_run)
        w.float64(self.heartbeat_age)
        w.float64(self.wrench_age)
        w.uint64(self.commands_sent)
        w.uint64(self.states_published)
        w.uint64(self.rejected_total)
        w.string_sequence([_raw(r) for r in self.reject_reasons])
        w.uint64_sequence(list(self.reject_counts))
        return w.to_bytes()

    @classmethod
    def _decode(cls, data: bytes) -> Self:
        r = CdrReader(data, cls.ros_type)
        stamp_ns, frame_id = r.header()
        link = r.string("link")
        output = r.string("output")
        reason = r.string("reason")
        vehicle_system = r.uint32("vehicle_system")
        armed = r.boolean("armed")
        custom_mode = r.uint32("custom_mode")
        mode_ok = r.boolean("mode_ok")
        dry_run = r.boolean("dry_run")
        heartbeat_age = r.float64("heartbeat_age")
        wrench_age = r.float64("wrench_age")
        commands_sent = r.uint64("commands_sent")
        states_published = r.uint64("states_published")
        rejected_total = r.uint64("rejected_total")
        reasons = r.string_sequence("reject_reasons")
        counts = r.uint64_sequence("reject_counts")
        r.finish()
        if len(reasons) != len(counts):
            msg = (
                f"{cls.ros_type}: reject_counts: expected as many counts as reject_reasons "
                f"({len(reasons)}), got {len(counts)}"
            )
            raise EncodingError(msg, reason=RejectReason.BAD_VALUE)
        return cls._trusted(
            stamp_ns,
            link,
            output,
            reason,
            vehicle_system,
            armed,
            custom_mode,
            mode_ok,
            dry_run,
            heartbeat_age,
            wrench_age,
            commands_sent,
            states_published,
            rejected_total,
            reasons,
            counts,
            frame_id,
        )


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class ControllerInput(Message):
    """One input dp-service applied, and the step: ``dp_hil_msgs/msg/ControllerInput``.

    See interfaces/dp_hil_msgs/msg/ControllerInput.msg (CONTROLLER_INPUT_MSG) for the fields.
    ``stamp_ns`` is the last new state answered before the input applied (0 with
    ``after_state`` False); ``kind`` is SETPOINT, RESET or BRIDGE_STATUS.
    """

    ros_type: ClassVar[str] = "dp_hil_msgs/msg/ControllerInput"
    schema_text: ClassVar[str] = CONTROLLER_INPUT_SCHEMA
    version: ClassVar[int] = 1
    """The definition's VERSION constant."""
    SETPOINT: ClassVar[int] = 0
    RESET: ClassVar[int] = 1
    BRIDGE_STATUS: ClassVar[int] = 2
    KINDS: ClassVar[tuple[str, ...]] = ("setpoint", "reset", "bridge status")
    """Names of the kinds, by value."""

    stamp_ns: int
    after_state: bool
    steps: int
    sequence: int
    kind: int
    superseded: int = 0
    refused: str = ""
    payload: bytes = b""
    frame_id: str = ""

    def __post_init__(self) -> None:
        p = "ControllerInput."
        _set(self, "refused", _frame(self.refused, p + "refused"))
        _set(self, "stamp_ns", _stamp(self.stamp_ns, p + "stamp_ns"))
        _set(self, "after_state", _flag(self.after_state, p + "after_state"))
        for name in ("steps", "sequence"):
            _set(self, name, _uint64(getattr(self, name), p + name))
        kind = _integer(self.kind, p + "kind", "")
        if not 0 <= kind < len(self.KINDS):
            names = ", ".join(self.KINDS)
            msg = f"{p}kind: expected 0..{len(self.KINDS) - 1} ({names}), got {kind}"
            raise ValueError(msg)
        _set(self, "kind", kind)
        _set(self, "superseded", _uint32(self.superseded, p + "superseded"))
        if not isinstance(self.payload, bytes | bytearray | memoryview):
            msg = f"{p}payload: expected bytes, got {type(self.payload).__name__}"
            raise ValueError(msg)
        _set(self, "payload", bytes(self.payload))
        _set(self, "frame_id", _frame(self.frame_id, p + "frame_id"))

    def to_bytes(self) -> bytes:
        """dp_hil_msgs/msg/ControllerInput in CDR."""
        w = CdrWriter()
        w.header(self.stamp_ns, _raw(self.frame_id))
        w.boolean(self.after_state)
        w.uint64(self.steps)
        w.uint64(self.sequence)
        w.uint8(self.kind)
        w.uint32(self.superseded)
        w.string(_raw(self.refused))
        w.octet_sequence(self.payload)
        return w.to_bytes()

    @classmethod
    def _decode(cls, data: bytes) -> Self:
        r = CdrReader(data, cls.ros_type)
        stamp_ns, frame_id = r.header()
        after_state = r.boolean("after_state")
        steps = r.uint64("steps")
        sequence = r.uint64("sequence")
        kind = r.uint8("kind")
        superseded = r.uint32("superseded")
        refused = r.string("refused")
        payload = r.octet_sequence("payload")
        r.finish()
        if kind >= len(cls.KINDS):
            msg = f"{cls.ros_type}: kind: expected 0..{len(cls.KINDS) - 1}, got {kind}"
            raise EncodingError(msg, reason=RejectReason.BAD_VALUE)
        return cls._trusted(stamp_ns, after_state, steps, sequence, kind, superseded, refused,
                            payload, frame_id)  # fmt: skip


MESSAGE_TYPES: Final[tuple[type[Message], ...]] = (
    VehicleState,
    Wrench,
    Setpoint,
    ControllerStatus,
    ThrusterCommand,
    BridgeStatus,
    ControllerInput,
)
"""Every dp-hil message type (what a wrong-type payload is identified against)."""

_SLOT_SETTERS: Final[Mapping[type[Message], tuple[Any, ...]]] = {
    cls: tuple(cls.__dict__[f.name].__set__ for f in fields(cls))  # type: ignore[arg-type]
    for cls in MESSAGE_TYPES
}

_BY_ROS_TYPE: Final[Mapping[str, type[Message]]] = {cls.ros_type: cls for cls in MESSAGE_TYPES}


def message_type(ros_type: str) -> type[Message]:
    """The message class for a ROS 2 type / MCAP schema name (e.g. when reading a recording).

    Raises:
        KeyError: naming the known types if ``ros_type`` is not one of them.
    """
    try:
        return _BY_ROS_TYPE[ros_type]
    except KeyError:
        msg = f"ros_type: expected one of {sorted(_BY_ROS_TYPE)}, got {ros_type!r}"
        raise KeyError(msg) from None
