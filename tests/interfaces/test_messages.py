"""The domain messages: round trips, byte-exact agreement with mcap_ros2, strict rejection."""

from __future__ import annotations

import dataclasses
import math
import re
import struct
from importlib import resources
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

from interfaces.cdr import MAX_STAMP_NS
from interfaces.errors import EncodingError, RejectReason
from interfaces.messages import (
    BRIDGE_STATUS_MSG,
    BRIDGE_STATUS_SCHEMA,
    CONTROLLER_INPUT_MSG,
    CONTROLLER_INPUT_SCHEMA,
    CONTROLLER_STATUS_MSG,
    CONTROLLER_STATUS_SCHEMA,
    MESSAGE_TYPES,
    ODOMETRY_SCHEMA,
    POSE_STAMPED_SCHEMA,
    THRUSTER_COMMAND_MSG,
    THRUSTER_COMMAND_SCHEMA,
    WORLD_FRAME,
    WRENCH_STAMPED_SCHEMA,
    BridgeStatus,
    ControllerInput,
    ControllerStatus,
    Message,
    Setpoint,
    ThrusterCommand,
    VehicleState,
    Wrench,
    message_type,
)

# --- independent mapping to ROS field dicts (mcap_ros2's serializer takes these) ---------------


def ros_header(stamp_ns: int, frame_id: str) -> dict[str, Any]:
    return {"stamp": {"sec": stamp_ns // 10**9, "nanosec": stamp_ns % 10**9}, "frame_id": frame_id}


def ros_pose(eta: Any) -> dict[str, Any]:
    x, y, z, qw, qx, qy, qz = (float(v) for v in eta)
    return {
        "position": {"x": x, "y": y, "z": z},
        "orientation": {"x": qx, "y": qy, "z": qz, "w": qw},
    }


def xyz(v: Any) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def floats(a: Any) -> list[float]:
    return [float(v) for v in a]


def to_ros(m: Message) -> dict[str, Any]:
    if isinstance(m, VehicleState):
        return {
            "header": ros_header(m.stamp_ns, m.frame_id),
            "child_frame_id": m.child_frame_id,
            "pose": {"pose": ros_pose(m.eta), "covariance": floats(m.pose_covariance)},
            "twist": {
                "twist": {"linear": xyz(m.nu[:3]), "angular": xyz(m.nu[3:])},
                "covariance": floats(m.twist_covariance),
            },
        }
    if isinstance(m, Wrench):
        return {
            "header": ros_header(m.stamp_ns, m.frame_id),
            "wrench": {"force": xyz(m.tau[:3]), "torque": xyz(m.tau[3:])},
        }
    if isinstance(m, Setpoint):
        return {"header": ros_header(m.stamp_ns, m.frame_id), "pose": ros_pose(m.eta_d)}
    if isinstance(m, ControllerStatus | BridgeStatus):
        d: dict[str, Any] = {"header": ros_header(m.stamp_ns, m.frame_id)}
        for f in dataclasses.fields(m):
            if f.name not in ("stamp_ns", "frame_id"):
                v = getattr(m, f.name)
                d[f.name] = floats(v) if isinstance(v, np.ndarray) else v
                d[f.name] = list(d[f.name]) if isinstance(v, tuple) else d[f.name]
        return d
    assert isinstance(m, ThrusterCommand)
    return {
        "header": ros_header(m.stamp_ns, m.frame_id),
        "force": floats(m.force),
        "pwm": floats(m.pwm),
        "tau_requested": floats(m.tau_requested),
        "tau_achieved": floats(m.tau_achieved),
        "saturated": list(m.saturated),
        "dry_run": m.dry_run,
    }


ENCODERS = {
    cls: serialize_dynamic(cls.ros_type, cls.schema_text)[cls.ros_type] for cls in MESSAGE_TYPES
}
DECODERS = {
    cls: generate_dynamic(cls.ros_type, cls.schema_text)[cls.ros_type] for cls in MESSAGE_TYPES
}


def mcap_encode(m: Message) -> bytes:
    return ENCODERS[type(m)](to_ros(m))


def stamp_of(ros: Any) -> int:
    return int(ros.header.stamp.sec) * 10**9 + int(ros.header.stamp.nanosec)


def eta_of(pose: Any) -> list[float]:
    p, q = pose.position, pose.orientation
    return [p.x, p.y, p.z, q.w, q.x, q.y, q.z]


def assert_decoded_equal(m: Message, ros: Any) -> None:
    """mcap_ros2's decoded object carries exactly the values of ``m``."""
    assert stamp_of(ros) == m.stamp_ns
    assert ros.header.frame_id == m.frame_id
    if isinstance(m, VehicleState):
        assert ros.child_frame_id == m.child_frame_id
        assert eta_of(ros.pose.pose) == m.eta.tolist()
        lin, ang = ros.twist.twist.linear, ros.twist.twist.angular
        assert [lin.x, lin.y, lin.z, ang.x, ang.y, ang.z] == m.nu.tolist()
        assert ros.pose.covariance == m.pose_covariance.tolist()
        assert ros.twist.covariance == m.twist_covariance.tolist()
    elif isinstance(m, Wrench):
        f, t = ros.wrench.force, ros.wrench.torque
        assert [f.x, f.y, f.z, t.x, t.y, t.z] == m.tau.tolist()
    elif isinstance(m, Setpoint):
        assert eta_of(ros.pose) == m.eta_d.tolist()
    else:
        for f in dataclasses.fields(m):
            if f.name not in ("stamp_ns", "frame_id"):
                v = getattr(m, f.name)
                expected = v.tolist() if isinstance(v, np.ndarray) else v
                expected = list(expected) if isinstance(expected, tuple) else expected
                assert getattr(ros, f.name) == expected, f.name


# --- strategies --------------------------------------------------------------------------------

finite = st.floats(allow_nan=False, allow_infinity=False)
moderate = st.floats(-1e6, 1e6, allow_nan=False)
frames = st.text(
    st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=16
)
stamps = st.integers(0, MAX_STAMP_NS)
u64 = st.integers(0, 2**64 - 1)


def vec(n: int, elements: st.SearchStrategy[float] = finite) -> st.SearchStrategy[np.ndarray]:
    return st.lists(elements, min_size=n, max_size=n).map(np.array)


@st.composite
def quaternions(draw: st.DrawFn) -> list[float]:
    q = np.array(draw(st.lists(st.floats(-1, 1), min_size=4, max_size=4)))
    n = float(np.linalg.norm(q))
    if n < 0.1:
        return [1.0, 0.0, 0.0, 0.0]
    return (q / n).tolist()


@st.composite
def poses(draw: st.DrawFn) -> list[float]:
    return draw(st.lists(moderate, min_size=3, max_size=3)) + draw(quaternions())


covariances = st.one_of(st.none(), vec(36))


@st.composite
def vehicle_states(draw: st.DrawFn) -> VehicleState:
    extra: dict[str, Any] = {}
    for name in ("pose_covariance", "twist_covariance"):
        c = draw(covariances)
        if c is not None:
            extra[name] = c
    return VehicleState(
        stamp_ns=draw(stamps),
        eta=draw(poses()),
        nu=draw(vec(6)),
        frame_id=draw(frames),
        child_frame_id=draw(frames),
        **extra,
    )


wrenches = st.builds(Wrench, stamp_ns=stamps, tau=vec(6), frame_id=frames)
# a setpoint decodes only in the contract's NED frame (test_setpoint_in_another_frame_is_refused)
setpoints = st.builds(Setpoint, stamp_ns=stamps, eta_d=poses(), frame_id=st.just(WORLD_FRAME))
bools6 = st.lists(st.booleans(), min_size=6, max_size=6).map(tuple)


@st.composite
def controller_statuses(draw: st.DrawFn) -> ControllerStatus:
    n = draw(st.integers(0, 4))
    return ControllerStatus(
        stamp_ns=draw(stamps),
        z1=draw(vec(6)),
        z2=draw(vec(6)),
        lyapunov_v=draw(finite),
        eta_e=draw(finite),
        theta_hat=draw(vec(12)),
        tau_d_hat=draw(vec(6)),
        tau_unsaturated=draw(vec(6)),
        saturated=draw(bools6),
        projected=draw(st.booleans()),
        adaptation_frozen=draw(bools6),
        singular=draw(st.booleans()),
        compute_time_ns=draw(u64),
        steps=draw(u64),
        rejected_total=draw(u64),
        reject_reasons=tuple(draw(st.lists(frames, min_size=n, max_size=n))),
        reject_counts=tuple(draw(st.lists(u64, min_size=n, max_size=n))),
        has_setpoint=draw(st.booleans()),
        frame_id=draw(frames),
    )


@st.composite
def thruster_commands(draw: st.DrawFn) -> ThrusterCommand:
    n = draw(st.integers(0, 10))
    return ThrusterCommand(
        stamp_ns=draw(stamps),
        force=draw(vec(n)),
        pwm=draw(vec(n)),
        tau_requested=draw(vec(6)),
        tau_achieved=draw(vec(6)),
        saturated=tuple(draw(st.lists(st.booleans(), min_size=n, max_size=n))),
        dry_run=draw(st.booleans()),
        frame_id=draw(frames),
    )


@st.composite
def bridge_statuses(draw: st.DrawFn) -> BridgeStatus:
    n = draw(st.integers(0, 4))
    u32 = st.integers(0, 2**32 - 1)
    return BridgeStatus(
        stamp_ns=draw(stamps),
        link=draw(frames),
        output=draw(frames),
        reason=draw(frames),
        vehicle_system=draw(u32),
        armed=draw(st.booleans()),
        custom_mode=draw(u32),
        mode_ok=draw(st.booleans()),
        dry_run=draw(st.booleans()),
        heartbeat_age=draw(finite),
        wrench_age=draw(finite),
        commands_sent=draw(u64),
        states_published=draw(u64),
        rejected_total=draw(u64),
        reject_reasons=tuple(draw(st.lists(frames, min_size=n, max_size=n))),
        reject_counts=tuple(draw(st.lists(u64, min_size=n, max_size=n))),
        frame_id=draw(frames),
    )


STRATEGIES: dict[type[Message], st.SearchStrategy[Any]] = {
    VehicleState: vehicle_states(),
    Wrench: wrenches,
    Setpoint: setpoints,
    ControllerStatus: controller_statuses(),
    ThrusterCommand: thruster_commands(),
    BridgeStatus: bridge_statuses(),
}
any_message = st.one_of(*STRATEGIES.values())


# --- examples ----------------------------------------------------------------------------------

STAMP = 1_700_000_000_123_456_789
Q = [math.cos(0.3), 0.0, 0.0, math.sin(0.3)]  # 0.6 rad about z (NED down): yaw


def example(cls: type[Message]) -> Message:
    if cls is VehicleState:
        return VehicleState(
            stamp_ns=STAMP, eta=[1.0, -2.0, 3.5, *Q], nu=[0.1, 0.2, 0.3, 0.4, 0.5, 0.6]
        )
    if cls is Wrench:
        return Wrench(stamp_ns=STAMP, tau=[10.0, -20.0, 30.0, 1.0, -2.0, 3.0])
    if cls is Setpoint:
        return Setpoint(stamp_ns=STAMP, eta_d=[4.0, 5.0, 6.0, *Q])
    if cls is ControllerStatus:
        return ControllerStatus(
            stamp_ns=STAMP,
            z1=np.arange(6.0),
            z2=-np.arange(6.0),
            lyapunov_v=12.5,
            eta_e=0.995,
            theta_hat=np.linspace(0, 11, 12),
            tau_d_hat=np.full(6, 0.5),
            tau_unsaturated=np.arange(6.0) * 100,
            saturated=(True, False, False, False, False, True),
            projected=True,
            adaptation_frozen=(False, True, False, False, False, False),
            singular=False,
            compute_time_ns=123_456,
            steps=42,
            rejected_total=3,
            reject_reasons=("non_finite", "truncated"),
            reject_counts=(1, 2),
            has_setpoint=True,
        )
    if cls is BridgeStatus:
        return BridgeStatus(
            stamp_ns=STAMP,
            link="up",
            output="neutral",
            reason="wrench_timeout",
            vehicle_system=1,
            armed=True,
            custom_mode=19,
            mode_ok=True,
            dry_run=False,
            heartbeat_age=0.25,
            wrench_age=0.5,
            commands_sent=1234,
            states_published=987,
            rejected_total=2,
            reject_reasons=("non_finite",),
            reject_counts=(2,),
        )
    if cls is ControllerInput:
        sp = Setpoint(stamp_ns=STAMP, eta_d=[4.0, 5.0, 6.0, *Q])
        return ControllerInput(
            stamp_ns=STAMP,
            after_state=True,
            steps=41,
            sequence=3,
            kind=ControllerInput.SETPOINT,
            superseded=2,
            refused="depth z = 6 m is below z_max = 5 m",
            payload=sp.to_bytes(),
        )
    assert cls is ThrusterCommand
    return ThrusterCommand(
        stamp_ns=STAMP,
        force=np.linspace(-40, 40, 8),
        pwm=np.linspace(1100, 1900, 8),
        tau_requested=np.arange(6.0),
        tau_achieved=np.arange(6.0) * 0.9,
        saturated=(True,) + (False,) * 7,
        dry_run=True,
    )


TYPES = pytest.mark.parametrize("cls", MESSAGE_TYPES, ids=lambda c: c.__name__)


# --- round trips and agreement with mcap_ros2 --------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(any_message)
def test_round_trip(m: Message) -> None:
    data = m.to_bytes()
    back = type(m).from_bytes(data)
    assert back == m
    assert back.to_bytes() == data


@settings(max_examples=150, deadline=None)
@given(any_message)
def test_bytes_equal_mcap_serializer_and_mcap_decodes_our_values(m: Message) -> None:
    data = m.to_bytes()
    assert data == mcap_encode(m)
    assert_decoded_equal(m, DECODERS[type(m)](data))


@settings(max_examples=150, deadline=None)
@given(any_message)
def test_we_decode_mcap_serialized_bytes(m: Message) -> None:
    assert type(m).from_bytes(mcap_encode(m)) == m


@TYPES
def test_schema_is_accepted_by_mcap_and_names_every_type(cls: type[Message]) -> None:
    decoders = generate_dynamic(cls.ros_type, cls.schema_text)
    pkg, _, name = cls.ros_type.split("/")
    assert {cls.ros_type, f"{pkg}/{name}", "std_msgs/Header", "builtin_interfaces/Time"} <= set(
        decoders
    )
    assert_decoded_equal(example(cls), decoders[cls.ros_type](example(cls).to_bytes()))


def test_schema_layout_is_rosbag2_style() -> None:
    sections = ODOMETRY_SCHEMA.split("=" * 80 + "\n")
    assert sections[0] == (
        "std_msgs/Header header\nstring child_frame_id\n"
        "geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n"
    )
    assert [s.splitlines()[0] for s in sections[1:]] == [
        "MSG: std_msgs/Header",
        "MSG: builtin_interfaces/Time",
        "MSG: geometry_msgs/PoseWithCovariance",
        "MSG: geometry_msgs/Pose",
        "MSG: geometry_msgs/Point",
        "MSG: geometry_msgs/Quaternion",
        "MSG: geometry_msgs/TwistWithCovariance",
        "MSG: geometry_msgs/Twist",
        "MSG: geometry_msgs/Vector3",
    ]
    assert "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n" in ODOMETRY_SCHEMA
    for schema, deps in [
        (
            WRENCH_STAMPED_SCHEMA,
            [
                "std_msgs/Header",
                "builtin_interfaces/Time",
                "geometry_msgs/Wrench",
                "geometry_msgs/Vector3",
            ],
        ),
        (
            POSE_STAMPED_SCHEMA,
            [
                "std_msgs/Header",
                "builtin_interfaces/Time",
                "geometry_msgs/Pose",
                "geometry_msgs/Point",
                "geometry_msgs/Quaternion",
            ],
        ),
        (CONTROLLER_STATUS_SCHEMA, ["std_msgs/Header", "builtin_interfaces/Time"]),
        (THRUSTER_COMMAND_SCHEMA, ["std_msgs/Header", "builtin_interfaces/Time"]),
        (BRIDGE_STATUS_SCHEMA, ["std_msgs/Header", "builtin_interfaces/Time"]),
        (CONTROLLER_INPUT_SCHEMA, ["std_msgs/Header", "builtin_interfaces/Time"]),
    ]:
        assert re.findall(r"^MSG: (\S+)$", schema, flags=re.MULTILINE) == deps


@pytest.mark.parametrize(
    ("filename", "text", "cls"),
    [
        ("ControllerStatus.msg", CONTROLLER_STATUS_MSG, ControllerStatus),
        ("ThrusterCommand.msg", THRUSTER_COMMAND_MSG, ThrusterCommand),
        ("BridgeStatus.msg", BRIDGE_STATUS_MSG, BridgeStatus),
        ("ControllerInput.msg", CONTROLLER_INPUT_MSG, ControllerInput),
    ],
)
def test_msg_files_are_the_schema_roots(filename: str, text: str, cls: type[Message]) -> None:
    package = resources.files("interfaces") / "dp_hil_msgs"
    on_disk = (package / "msg" / filename).read_text(encoding="utf-8")
    assert on_disk == text
    assert cls.schema_text.startswith(text + "=" * 80 + "\n")
    assert "uint8 VERSION = 1\n" in text
    assert cls.version == 1  # type: ignore[attr-defined]


def test_class_variables() -> None:
    assert [c.ros_type for c in MESSAGE_TYPES] == [
        "nav_msgs/msg/Odometry",
        "geometry_msgs/msg/WrenchStamped",
        "geometry_msgs/msg/PoseStamped",
        "dp_hil_msgs/msg/ControllerStatus",
        "dp_hil_msgs/msg/ThrusterCommand",
        "dp_hil_msgs/msg/BridgeStatus",
        "dp_hil_msgs/msg/ControllerInput",
    ]
    assert VehicleState.schema_text is ODOMETRY_SCHEMA
    for cls in MESSAGE_TYPES:
        assert message_type(cls.ros_type) is cls
    with pytest.raises(KeyError, match="ros_type: expected one of"):
        message_type("std_msgs/msg/String")


# --- wire layout of the ROS conventions -------------------------------------------------------


def test_vehicle_state_wire_fields() -> None:
    m = example(VehicleState)
    ros = DECODERS[VehicleState](m.to_bytes())
    assert (ros.header.stamp.sec, ros.header.stamp.nanosec) == (1_700_000_000, 123_456_789)
    assert (ros.header.frame_id, ros.child_frame_id) == ("ned", "base_link_frd")
    q = ros.pose.pose.orientation
    assert (q.x, q.y, q.z, q.w) == (0.0, 0.0, math.sin(0.3), math.cos(0.3))  # ROS order
    assert (ros.pose.pose.position.x, ros.pose.pose.position.z) == (1.0, 3.5)
    assert (ros.twist.twist.linear.x, ros.twist.twist.angular.z) == (0.1, 0.6)
    assert ros.pose.covariance == [0.0] * 36 and ros.twist.covariance == [0.0] * 36
    # header, stamp, "ned" length + 4 bytes, child length + 14 bytes, 6 to align, 85 float64
    assert len(m.to_bytes()) == 4 + 8 + 4 + 4 + 4 + 14 + 6 + 85 * 8


def test_wrench_and_setpoint_wire_fields() -> None:
    w = DECODERS[Wrench](example(Wrench).to_bytes())
    assert w.header.frame_id == "base_link_frd"
    assert (w.wrench.force.y, w.wrench.torque.z) == (-20.0, 3.0)
    s = DECODERS[Setpoint](example(Setpoint).to_bytes())
    assert s.header.frame_id == "ned"
    assert (s.pose.orientation.z, s.pose.orientation.w) == (math.sin(0.3), math.cos(0.3))


def test_covariance_is_carried_through() -> None:
    m = example(VehicleState)
    ros = to_ros(m)
    ros["pose"]["covariance"] = [float(i) for i in range(36)]
    ros["twist"]["covariance"][35] = -1.0
    data = ENCODERS[VehicleState](ros)
    back = VehicleState.from_bytes(data)
    assert back.pose_covariance.tolist() == list(range(36))
    assert back.twist_covariance.tolist() == [0.0] * 35 + [-1.0]
    assert back.to_bytes() == data


@pytest.mark.parametrize(
    ("stamp_ns", "sec", "nanosec"),
    [
        (0, 0, 0),
        (999_999_999, 0, 999_999_999),
        (1_700_000_000_999_999_999, 1_700_000_000, 999_999_999),
        (MAX_STAMP_NS, 2**31 - 1, 999_999_999),
    ],
)
def test_stamp_split_is_exact(stamp_ns: int, sec: int, nanosec: int) -> None:
    m = Wrench(stamp_ns=stamp_ns, tau=np.zeros(6))
    ros = DECODERS[Wrench](m.to_bytes())
    assert (ros.header.stamp.sec, ros.header.stamp.nanosec) == (sec, nanosec)
    assert Wrench.from_bytes(m.to_bytes()).stamp_ns == stamp_ns
    assert Wrench(stamp_ns=np.int64(stamp_ns), tau=np.zeros(6)).stamp_ns == stamp_ns


# --- construction ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("stamp", "match"),
    [
        (
            -1,
            r"Wrench\.stamp_ns: expected 0\.\.2147483647999999999 ns "
            r"\(builtin_interfaces/Time\), got -1",
        ),
        (MAX_STAMP_NS + 1, r"Wrench\.stamp_ns: expected 0\.\.\d+ ns .*, got 2147483648000000000"),
        (1.0, r"Wrench\.stamp_ns: expected an int of ns, got float 1\.0"),
        (True, r"Wrench\.stamp_ns: expected an int of ns, got bool True"),
    ],
)
def test_bad_stamp_rejected_at_construction(stamp: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Wrench(stamp_ns=stamp, tau=np.zeros(6))  # type: ignore[arg-type]


def test_construction_normalises_a_near_unit_quaternion() -> None:
    q = np.array(Q) * 1.0009
    m = VehicleState(stamp_ns=0, eta=[0, 0, 0, *q], nu=np.zeros(6))
    np.testing.assert_allclose(m.eta[3:], Q, rtol=0, atol=1e-15)
    assert abs(float(m.eta[3:] @ m.eta[3:]) - 1.0) < 4e-15
    s = Setpoint(stamp_ns=0, eta_d=[0, 0, 0, *q])
    np.testing.assert_allclose(s.eta_d[3:], Q, rtol=0, atol=1e-15)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (
            lambda: VehicleState(stamp_ns=0, eta=[0, 0, 0, 1.01, 0, 0, 0], nu=np.zeros(6)),
            r"VehicleState\.eta\[3:7\] \(quaternion\): expected a unit quaternion \[w, x, y, z\] "
            r"\(norm within 0\.001 of 1\), got norm 1\.01",
        ),
        (lambda: Setpoint(stamp_ns=0, eta_d=np.zeros(7)), r"Setpoint\.eta_d\[3:7\].*got norm 0"),
        (
            lambda: VehicleState(stamp_ns=0, eta=np.zeros(6), nu=np.zeros(6)),
            r"VehicleState\.eta: expected shape \(7,\), got \(6,\)",
        ),
        (
            lambda: VehicleState(
                stamp_ns=0, eta=[0, 0, 0, 1, 0, 0, 0], nu=[0, 0, math.nan, 0, 0, 0]
            ),
            r"VehicleState\.nu: expected finite numbers",
        ),
        (
            lambda: VehicleState(
                stamp_ns=0, eta=[0, 0, 0, 1, 0, 0, 0], nu=np.zeros(6), pose_covariance=np.zeros(35)
            ),
            r"VehicleState\.pose_covariance: expected shape \(36,\), got \(35,\)",
        ),
        (
            lambda: VehicleState(
                stamp_ns=0, eta=[0, 0, 0, 1, 0, 0, 0], nu=np.zeros(6), frame_id="a\0"
            ),
            r"VehicleState\.frame_id: expected a string without NUL characters",
        ),
        (
            lambda: Wrench(stamp_ns=0, tau=np.zeros(6), frame_id=None),
            r"Wrench\.frame_id: expected a str, got NoneType",
        ),
        (
            lambda: Wrench(stamp_ns=0, tau=[1, 2, 3]),
            r"Wrench\.tau: expected shape \(6,\), got \(3,\)",
        ),
        (
            lambda: dataclasses.replace(example(ControllerStatus), reject_counts=(1,)),
            r"ControllerStatus\.reject_counts: expected as many counts as reject_reasons "
            r"\(2\), got 1",
        ),
        (
            lambda: dataclasses.replace(example(ControllerStatus), reject_counts=(1, -1)),
            r"ControllerStatus\.reject_counts\[1\]: expected 0\.\.2\*\*64-1 \(uint64\), got -1",
        ),
        (
            lambda: dataclasses.replace(example(ControllerStatus), saturated=(True,) * 5),
            r"ControllerStatus\.saturated: expected 6 bools, got 5",
        ),
        (
            lambda: dataclasses.replace(example(ControllerStatus), saturated=(1,) * 6),
            r"ControllerStatus\.saturated\[0\]: expected a bool, got int 1",
        ),
        (
            lambda: dataclasses.replace(example(ControllerStatus), lyapunov_v=math.inf),
            r"ControllerStatus\.lyapunov_v: expected a finite number, got inf",
        ),
        (
            lambda: dataclasses.replace(example(ControllerStatus), steps=2**64),
            r"ControllerStatus\.steps: expected 0\.\.2\*\*64-1 \(uint64\), "
            r"got 18446744073709551616",
        ),
        (
            lambda: dataclasses.replace(example(ControllerStatus), theta_hat=np.zeros(6)),
            r"ControllerStatus\.theta_hat: expected shape \(12,\), got \(6,\)",
        ),
        (
            lambda: dataclasses.replace(example(ThrusterCommand), pwm=np.zeros(7)),
            r"ThrusterCommand\.pwm \(one per force\): expected shape \(8,\), got \(7,\)",
        ),
        (
            lambda: dataclasses.replace(example(ThrusterCommand), saturated=(False,) * 9),
            r"ThrusterCommand\.saturated \(one per force\): expected 8 bools, got 9",
        ),
        (
            lambda: dataclasses.replace(example(ThrusterCommand), force=5.0),
            r"ThrusterCommand\.force: expected a 1-D sequence of numbers, got float",
        ),
        (
            lambda: dataclasses.replace(example(ThrusterCommand), dry_run="yes"),
            r"ThrusterCommand\.dry_run: expected a bool, got str 'yes'",
        ),
        (
            lambda: dataclasses.replace(example(BridgeStatus), custom_mode=2**32),
            r"BridgeStatus\.custom_mode: expected 0\.\.2\*\*32-1 \(uint32\), got 4294967296",
        ),
        (
            lambda: dataclasses.replace(example(BridgeStatus), heartbeat_age=math.nan),
            r"BridgeStatus\.heartbeat_age: expected a finite number, got nan",
        ),
        (
            lambda: dataclasses.replace(example(BridgeStatus), reject_counts=()),
            r"BridgeStatus\.reject_counts: expected as many counts as reject_reasons \(1\), got 0",
        ),
        (
            lambda: dataclasses.replace(example(BridgeStatus), link="lost\x00"),
            r"BridgeStatus\.link",
        ),
    ],
)
def test_construction_rejects_with_the_field_named(make: Any, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make()


def test_numpy_scalars_are_accepted() -> None:
    m = dataclasses.replace(
        example(ControllerStatus),
        lyapunov_v=np.float64(2.0),
        steps=np.uint64(7),
        projected=np.bool_(True),
        saturated=tuple(np.zeros(6, dtype=bool)),
    )
    assert (m.lyapunov_v, m.steps, m.projected, m.saturated) == (2.0, 7, True, (False,) * 6)
    assert type(m.lyapunov_v) is float and type(m.steps) is int and type(m.projected) is bool


def test_messages_own_read_only_copies_and_never_touch_their_inputs() -> None:
    eta = np.array([1.0, 2.0, 3.0, *Q])
    nu = np.arange(6.0)
    eta0, nu0 = eta.copy(), nu.copy()
    m = VehicleState(stamp_ns=1, eta=eta, nu=nu)
    data = m.to_bytes()
    eta[0] = 99.0
    nu[:] = -1.0
    assert m.eta[0] == 1.0 and m.nu.tolist() == nu0.tolist()
    assert eta.flags.writeable and nu.flags.writeable
    decoded = VehicleState.from_bytes(data)
    for msg in (m, decoded):
        for a in (msg.eta, msg.nu, msg.pose_covariance, msg.twist_covariance):
            with pytest.raises(ValueError, match="read-only"):
                a[0] = 5.0
    assert m.to_bytes() == data and decoded == m
    np.testing.assert_array_equal(eta0[1:], eta[1:])
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.stamp_ns = 2  # type: ignore[misc]


def test_equality_is_by_value_and_messages_are_unhashable() -> None:
    a = example(VehicleState)
    assert a == VehicleState.from_bytes(a.to_bytes())
    assert a != dataclasses.replace(a, nu=a.nu + 1e-12)
    assert a != dataclasses.replace(a, frame_id="world")
    assert a != example(Wrench)
    with pytest.raises(TypeError, match="unhashable"):
        hash(a)


@TYPES
def test_from_bytes_accepts_any_buffer(cls: type[Message]) -> None:
    data = example(cls).to_bytes()
    for buf in (bytearray(data), memoryview(data)):
        assert cls.from_bytes(buf) == example(cls)


# --- strict decoding: every rejection reason ---------------------------------------------------


def rejected(cls: type[Message], data: bytes) -> EncodingError:
    with pytest.raises(EncodingError) as info:
        cls.from_bytes(data)
    return info.value


@TYPES
@pytest.mark.parametrize("pad", [1, 2, 3])
def test_zero_padding_is_accepted(cls: type[Message], pad: int) -> None:
    data = example(cls).to_bytes()
    assert cls.from_bytes(data + b"\x00" * pad) == example(cls)
    declared = data[:3] + bytes([pad]) + data[4:]  # Cyclone DDS writes the count into the header
    assert cls.from_bytes(declared + b"\x00" * pad) == example(cls)


@TYPES
def test_nonzero_padding_is_rejected(cls: type[Message]) -> None:
    err = rejected(cls, example(cls).to_bytes() + b"\x00\x07")
    assert err.reason is RejectReason.BAD_PADDING
    assert str(err) == f"{cls.ros_type}: expected 2 zero padding bytes after the message, got 00 07"


@TYPES
def test_too_long_is_rejected(cls: type[Message]) -> None:
    data = example(cls).to_bytes()
    err = rejected(cls, data + b"\x00" * 4)
    assert err.reason is RejectReason.TOO_LONG
    assert str(err) == (
        f"{cls.ros_type}: expected {len(data)} bytes plus at most 3 padding bytes, got "
        f"{len(data) + 4} (4 extra)"
    )


@TYPES
def test_truncated_is_rejected(cls: type[Message]) -> None:
    data = example(cls).to_bytes()
    err = rejected(cls, data[:-1])
    assert err.reason is RejectReason.TRUNCATED
    assert str(err).startswith(f"{cls.ros_type}: ")
    assert re.search(r"expected \d+ (more )?bytes|needs at least \d+ bytes", str(err))
    for n in range(len(data)):  # every prefix is rejected, none crashes or passes
        assert rejected(cls, data[:n]).reason in (RejectReason.TRUNCATED, RejectReason.WRONG_TYPE)
    assert str(rejected(cls, b"")) == (
        f"{cls.ros_type}: expected at least the 4-byte CDR header, got 0 bytes"
    )


def test_truncation_messages_name_the_field() -> None:
    data = example(VehicleState).to_bytes()
    assert str(rejected(VehicleState, data[:-1])) == (
        "nav_msgs/msg/Odometry: expected 724 bytes, got 723 (truncated by 1)"
    )
    assert str(rejected(VehicleState, data[:14])) == (
        "nav_msgs/msg/Odometry: header.frame_id: expected a string length at byte 12, got 14 "
        "bytes in all"
    )
    assert str(rejected(VehicleState, data[:22])) == (
        "nav_msgs/msg/Odometry: child_frame_id: expected a string length at byte 20, got 22 "
        "bytes in all"
    )
    assert str(rejected(VehicleState, data[:30])) == (
        "nav_msgs/msg/Odometry: child_frame_id: string of 14 bytes runs past the end of the "
        "30-byte payload"
    )
    data = example(ThrusterCommand).to_bytes()
    assert str(rejected(ThrusterCommand, data[:-1])) == (
        "dp_hil_msgs/msg/ThrusterCommand: dry_run: expected 1 more bytes at byte "
        f"{len(data) - 1}, got 0 (payload of {len(data) - 1} bytes)"
    )


@TYPES
@pytest.mark.parametrize("header", [b"\x00\x00\x00\x00", b"\x00\x03\x00\x00", b"\x00\x01\x00\x09"])
def test_bad_header_is_rejected(cls: type[Message], header: bytes) -> None:
    err = rejected(cls, header + example(cls).to_bytes()[4:])
    assert err.reason is RejectReason.BAD_HEADER
    assert str(err).startswith(f"{cls.ros_type}: expected CDR encapsulation header 00 01 00 00")
    assert str(err).endswith(f"got {header.hex(' ')}")


PAIRS = [(a, b) for a in MESSAGE_TYPES for b in MESSAGE_TYPES if a is not b]


@pytest.mark.parametrize(
    ("sent", "cls"), PAIRS, ids=[f"{a.__name__}-as-{b.__name__}" for a, b in PAIRS]
)
def test_wrong_type_is_rejected_and_named(sent: type[Message], cls: type[Message]) -> None:
    data = example(sent).to_bytes()
    err = rejected(cls, data)
    assert err.reason is RejectReason.WRONG_TYPE
    assert str(err).startswith(
        f"{cls.ros_type}: wrong type: expected a {cls.ros_type} payload, got {len(data)} bytes "
        f"that decode as a valid {sent.ros_type} (read as {cls.ros_type}: "
    )
    assert isinstance(err.__cause__, EncodingError)


def test_wrong_type_message_for_a_wrench_sent_as_state() -> None:
    err = rejected(VehicleState, example(Wrench).to_bytes())
    assert str(err) == (
        "nav_msgs/msg/Odometry: wrong type: expected a nav_msgs/msg/Odometry payload, got 84 bytes "
        "that decode as a valid geometry_msgs/msg/WrenchStamped (read as nav_msgs/msg/Odometry: "
        "expected 716 bytes, got 84 (truncated by 632))"
    )


def with_ros(cls: type[Message], change: Any) -> bytes:
    ros = to_ros(example(cls))
    change(ros)
    return ENCODERS[cls](ros)


@pytest.mark.parametrize(
    ("cls", "change", "text"),
    [
        (
            VehicleState,
            lambda r: r["twist"]["twist"]["angular"].update(z=math.nan),
            "twist.twist.angular.z: expected a finite number, got nan",
        ),
        (
            VehicleState,
            lambda r: r["pose"]["covariance"].__setitem__(7, math.inf),
            "pose.covariance[7]: expected a finite number, got inf",
        ),
        (
            Wrench,
            lambda r: r["wrench"]["force"].update(x=-math.inf),
            "wrench.force.x: expected a finite number, got -inf",
        ),
        (
            Setpoint,
            lambda r: r["pose"]["position"].update(y=math.nan),
            "pose.position.y: expected a finite number, got nan",
        ),
        (
            ControllerStatus,
            lambda r: r.update(eta_e=math.nan),
            "eta_e: expected a finite number, got nan",
        ),
        (
            ControllerStatus,
            lambda r: r["theta_hat"].__setitem__(11, math.inf),
            "theta_hat[11]: expected a finite number, got inf",
        ),
        (
            ThrusterCommand,
            lambda r: r["pwm"].__setitem__(3, math.nan),
            "pwm[3]: expected a finite number, got nan",
        ),
        (
            BridgeStatus,
            lambda r: r.update(wrench_age=math.inf),
            "wrench_age: expected a finite number, got inf",
        ),
    ],
)
def test_non_finite_is_rejected(cls: type[Message], change: Any, text: str) -> None:
    err = rejected(cls, with_ros(cls, change))
    assert err.reason is RejectReason.NON_FINITE
    assert str(err) == f"{cls.ros_type}: {text}"


def test_finite_values_whose_sum_overflows_are_accepted() -> None:
    m = Wrench(stamp_ns=0, tau=[1.7e308, 1.7e308, -1.7e308, 1e308, 1e308, 1e308])
    assert Wrench.from_bytes(m.to_bytes()) == m


@pytest.mark.parametrize(
    ("cls", "field", "q", "norm"),
    [
        (VehicleState, "pose.pose.orientation", (0.0, 0.0, 0.0, 0.0), "0"),
        (VehicleState, "pose.pose.orientation", (0.0, 0.0, 0.0, 1.01), "1.01"),
        (Setpoint, "pose.orientation", (0.6, 0.0, 0.0, 0.6), "0.848528"),
    ],
)
def test_bad_quaternion_is_rejected(
    cls: type[Message], field: str, q: tuple[float, ...], norm: str
) -> None:
    def change(r: dict[str, Any]) -> None:
        pose = r["pose"]["pose"] if cls is VehicleState else r["pose"]
        pose["orientation"] = dict(zip("xyzw", q, strict=True))

    err = rejected(cls, with_ros(cls, change))
    assert err.reason is RejectReason.BAD_QUATERNION
    assert str(err) == (
        f"{cls.ros_type}: {field}: expected a unit quaternion (norm within 0.001 of 1), got norm "
        f"{norm} from (x, y, z, w) = {q}"
    )


def test_near_unit_quaternion_is_normalised_on_decode() -> None:
    x, y, z, w = 0.1, -0.2, 0.3, math.sqrt(1 - 0.14)
    k = 1.0008
    data = with_ros(
        VehicleState,
        lambda r: r["pose"]["pose"].update(
            orientation={"x": k * x, "y": k * y, "z": k * z, "w": k * w}
        ),
    )
    m = VehicleState.from_bytes(data)
    np.testing.assert_allclose(m.eta[3:], [w, x, y, z], rtol=0, atol=1e-15)
    assert abs(float(m.eta[3:] @ m.eta[3:]) - 1.0) < 4e-15


def patched(cls: type[Message], old: bytes, new: bytes) -> bytes:
    data = example(cls).to_bytes()
    assert data.count(old) == 1 and len(old) == len(new)
    return data.replace(old, new)


@pytest.mark.parametrize(
    ("cls", "old", "new", "text"),
    [
        (
            VehicleState,
            b"ned\x00",
            b"n\xffd\x00",
            "header.frame_id: expected UTF-8, got b'n\\xffd' (invalid start byte at byte 1)",
        ),
        (
            VehicleState,
            b"base_link_frd\x00",
            b"base_link_frdX",
            "child_frame_id: expected a NUL-terminated string, got last byte 0x58",
        ),
        (
            Wrench,
            b"base_link_frd\x00",
            b"base\x00link_frd\x00",
            "header.frame_id: expected one NUL at the end, got a NUL at byte 4",
        ),
        (
            Setpoint,
            b"ned\x00",
            b"ne\xc3\x00",
            "header.frame_id: expected UTF-8, got b'ne\\xc3' (unexpected end of data at byte 2)",
        ),
        (
            ControllerStatus,
            b"truncated\x00",
            b"truncated!",
            "reject_reasons[1]: expected a NUL-terminated string, got last byte 0x21",
        ),
        (
            ThrusterCommand,
            b"base_link_frd\x00",
            b"base_link_fr\xe9\x00",
            "header.frame_id: expected UTF-8, got b'base_link_fr\\xe9' (unexpected end of data at "
            "byte 12)",
        ),
    ],
)
def test_bad_string_is_rejected(cls: type[Message], old: bytes, new: bytes, text: str) -> None:
    err = rejected(cls, patched(cls, old, new))
    assert err.reason is RejectReason.BAD_STRING
    assert str(err) == f"{cls.ros_type}: {text}"


@pytest.mark.parametrize("frame", ["base_link_frd", "map", "", "NED", "ned "])
def test_setpoint_in_another_frame_is_refused(frame: str) -> None:
    # taken as NED, a body-frame or z-up pose would send the vehicle somewhere else
    data = Setpoint(stamp_ns=1, eta_d=[1.0, 2.0, 3.0, *Q], frame_id=frame).to_bytes()
    err = rejected(Setpoint, data)
    assert err.reason is RejectReason.BAD_VALUE
    assert str(err) == (f"geometry_msgs/msg/PoseStamped: header.frame_id: expected 'ned' (a "
                        f"setpoint is a NED pose), got {frame!r}")  # fmt: skip
    ned = Setpoint(stamp_ns=1, eta_d=[1.0, 2.0, 3.0, *Q]).to_bytes()
    assert Setpoint.from_bytes(ned).frame_id == WORLD_FRAME


def test_zero_length_string_is_read_as_empty() -> None:
    # header: stamp 8 bytes, then frame_id length 1 and its NUL; 0 instead leaves a zero pad byte
    data = Wrench(stamp_ns=1, tau=np.ones(6), frame_id="").to_bytes()
    assert data[12:17] == b"\x01\x00\x00\x00\x00"
    m = Wrench.from_bytes(data[:12] + b"\x00" + data[13:])
    assert (m.frame_id, m.tau.tolist()) == ("", [1.0] * 6)


@pytest.mark.parametrize(
    ("cls", "change", "text"),
    [
        (
            Wrench,
            lambda r: r["header"]["stamp"].update(sec=-1),
            "header.stamp.sec: expected >= 0 (stamps are non-negative ns), got -1",
        ),
        (
            VehicleState,
            lambda r: r["header"]["stamp"].update(nanosec=10**9),
            "header.stamp.nanosec: expected 0..999999999, got 1000000000",
        ),
        (
            ControllerStatus,
            lambda r: r.update(reject_counts=[1]),
            "reject_counts: expected as many counts as reject_reasons (2), got 1",
        ),
        (
            ThrusterCommand,
            lambda r: r.update(pwm=r["pwm"][:7]),
            "pwm: expected one per thruster (8, as force), got 7",
        ),
        (
            ThrusterCommand,
            lambda r: r.update(saturated=[True]),
            "saturated: expected one per thruster (8, as force), got 1",
        ),
        (
            BridgeStatus,
            lambda r: r.update(reject_reasons=[]),
            "reject_counts: expected as many counts as reject_reasons (0), got 1",
        ),
    ],
)
def test_bad_value_is_rejected(cls: type[Message], change: Any, text: str) -> None:
    err = rejected(cls, with_ros(cls, change))
    assert err.reason is RejectReason.BAD_VALUE
    assert str(err) == f"{cls.ros_type}: {text}"


def test_bool_byte_other_than_0_or_1_is_rejected() -> None:
    data = bytearray(example(ThrusterCommand).to_bytes())
    assert data[-1] == 1  # dry_run
    data[-1] = 2
    err = rejected(ThrusterCommand, bytes(data))
    assert err.reason is RejectReason.BAD_VALUE
    assert (
        str(err) == "dp_hil_msgs/msg/ThrusterCommand: dry_run: expected a bool byte 0 or 1, got 2"
    )


def test_decoding_does_not_keep_or_change_the_payload() -> None:
    data = bytearray(example(VehicleState).to_bytes())
    before = bytes(data)
    m = VehicleState.from_bytes(data)
    assert bytes(data) == before
    struct.pack_into("<d", data, len(data) - 8, 123.0)  # change the caller's buffer afterwards
    assert m == example(VehicleState)


def test_bool_byte_in_the_status_block_is_rejected_with_its_name() -> None:
    off = example(ControllerStatus).to_bytes()
    on = dataclasses.replace(example(ControllerStatus), singular=True).to_bytes()
    (offset,) = [i for i, (a, b) in enumerate(zip(off, on, strict=True)) if a != b]
    data = bytearray(on)
    data[offset] = 7
    err = rejected(ControllerStatus, bytes(data))
    assert err.reason is RejectReason.BAD_VALUE
    assert (
        str(err) == "dp_hil_msgs/msg/ControllerStatus: singular: expected a bool byte 0 or 1, got 7"
    )


def test_wrench_bytes_by_hand() -> None:
    # Independent of any serializer: header, stamp, frame length + "base_link_frd\0" (body 26),
    # 6 zero bytes to body offset 32, then force x y z and torque x y z.
    expected = (
        b"\x00\x01\x00\x00"
        + struct.pack("<iII", 1_700_000_000, 123_456_789, 14)
        + b"base_link_frd\x00"
        + bytes(6)
        + struct.pack("<6d", 10.0, -20.0, 30.0, 1.0, -2.0, 3.0)
    )
    assert example(Wrench).to_bytes() == expected
    assert len(expected) == 84
