"""The ros2msg schema text of every dp-hil message, as MCAP and rosbag2 store it.

Each schema is the top-level definition, then each dependency after a line of 80 '=' and
``MSG: pkg/Type``, depth first in order of use, once. The project's own types are read from the
.msg files of the dp_hil_msgs package (:data:`MSG_PACKAGE`); the standard ones are written here.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Final

__all__ = [
    "BRIDGE_STATUS_MSG",
    "BRIDGE_STATUS_SCHEMA",
    "CLOCK_SCHEMA",
    "CONTROLLER_INPUT_MSG",
    "CONTROLLER_INPUT_SCHEMA",
    "CONTROLLER_STATUS_MSG",
    "CONTROLLER_STATUS_SCHEMA",
    "LIVELINESS_EVENT_MSG",
    "LIVELINESS_EVENT_SCHEMA",
    "MSG_PACKAGE",
    "ODOMETRY_SCHEMA",
    "POSE_STAMPED_SCHEMA",
    "RAW_SAMPLE_MSG",
    "RAW_SAMPLE_SCHEMA",
    "THRUSTER_COMMAND_MSG",
    "THRUSTER_COMMAND_SCHEMA",
    "WRENCH_STAMPED_SCHEMA",
]

_STANDARD_DEFINITIONS: Final[Mapping[str, str]] = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
    "geometry_msgs/PoseWithCovariance": "geometry_msgs/Pose pose\nfloat64[36] covariance\n",
    "geometry_msgs/Twist": "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n",
    "geometry_msgs/TwistWithCovariance": "geometry_msgs/Twist twist\nfloat64[36] covariance\n",
    "geometry_msgs/Wrench": "geometry_msgs/Vector3 force\ngeometry_msgs/Vector3 torque\n",
    "geometry_msgs/PoseStamped": "std_msgs/Header header\ngeometry_msgs/Pose pose\n",
    "geometry_msgs/WrenchStamped": "std_msgs/Header header\ngeometry_msgs/Wrench wrench\n",
    "rosgraph_msgs/Clock": "builtin_interfaces/Time clock\n",
    "nav_msgs/Odometry": (
        "std_msgs/Header header\n"
        "string child_frame_id\n"
        "geometry_msgs/PoseWithCovariance pose\n"
        "geometry_msgs/TwistWithCovariance twist\n"
    ),
}

MSG_PACKAGE: Final = Path(__file__).resolve().parent / "dp_hil_msgs"
"""The ROS 2 interface package dp_hil_msgs (package.xml, CMakeLists.txt, msg/*.msg): its .msg
files are the one source of the project's own types, read here."""


def _msg_text(name: str) -> str:
    return (MSG_PACKAGE / "msg" / f"{name}.msg").read_text(encoding="utf-8")


CONTROLLER_STATUS_MSG: Final = _msg_text("ControllerStatus")
"""Text of dp_hil_msgs/msg/ControllerStatus.msg."""
THRUSTER_COMMAND_MSG: Final = _msg_text("ThrusterCommand")
"""Text of dp_hil_msgs/msg/ThrusterCommand.msg."""
BRIDGE_STATUS_MSG: Final = _msg_text("BridgeStatus")
"""Text of dp_hil_msgs/msg/BridgeStatus.msg."""
CONTROLLER_INPUT_MSG: Final = _msg_text("ControllerInput")
"""Text of dp_hil_msgs/msg/ControllerInput.msg."""
LIVELINESS_EVENT_MSG: Final = _msg_text("LivelinessEvent")
"""Text of dp_hil_msgs/msg/LivelinessEvent.msg (the recorder's log of liveliness tokens)."""
RAW_SAMPLE_MSG: Final = _msg_text("RawSample")
"""Text of dp_hil_msgs/msg/RawSample.msg (the recorder's wrapper of a key of unknown type)."""

_SEPARATOR: Final = "=" * 80


def _dependencies(text: str) -> Iterator[str]:
    """Fully qualified message types used by the fields of one .msg text, in order."""
    for line in text.splitlines():
        tokens = line.split("#", 1)[0].split()
        if len(tokens) < 2 or "=" in line.split("#", 1)[0]:
            continue  # blank, comment or constant
        base = tokens[0].split("[", 1)[0]
        if "/" in base:
            yield base


def _schema_text(root_text: str) -> str:
    """ros2msg schema: the root text, then every dependency depth-first in order of use, once."""
    parts = [root_text]
    seen: set[str] = set()

    def visit(text: str) -> None:
        for dep in _dependencies(text):
            if dep not in seen:
                seen.add(dep)
                parts.append(f"{_SEPARATOR}\nMSG: {dep}\n{_STANDARD_DEFINITIONS[dep]}")
                visit(_STANDARD_DEFINITIONS[dep])

    visit(root_text)
    return "".join(parts)


ODOMETRY_SCHEMA: Final = _schema_text(_STANDARD_DEFINITIONS["nav_msgs/Odometry"])
WRENCH_STAMPED_SCHEMA: Final = _schema_text(_STANDARD_DEFINITIONS["geometry_msgs/WrenchStamped"])
POSE_STAMPED_SCHEMA: Final = _schema_text(_STANDARD_DEFINITIONS["geometry_msgs/PoseStamped"])
CLOCK_SCHEMA: Final = _schema_text(_STANDARD_DEFINITIONS["rosgraph_msgs/Clock"])
CONTROLLER_STATUS_SCHEMA: Final = _schema_text(CONTROLLER_STATUS_MSG)
THRUSTER_COMMAND_SCHEMA: Final = _schema_text(THRUSTER_COMMAND_MSG)
BRIDGE_STATUS_SCHEMA: Final = _schema_text(BRIDGE_STATUS_MSG)
CONTROLLER_INPUT_SCHEMA: Final = _schema_text(CONTROLLER_INPUT_MSG)
LIVELINESS_EVENT_SCHEMA: Final = _schema_text(LIVELINESS_EVENT_MSG)
RAW_SAMPLE_SCHEMA: Final = _schema_text(RAW_SAMPLE_MSG)
