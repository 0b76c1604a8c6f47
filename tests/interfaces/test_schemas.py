"""interfaces.schemas: ros2msg schema text as rosbag2 writes it (root, then dependencies once)."""

from __future__ import annotations

from interfaces import schemas
from interfaces.messages import MESSAGE_TYPES


def test_odometry_schema_lists_each_dependency_once_depth_first() -> None:
    text = schemas.ODOMETRY_SCHEMA
    deps = [line.removeprefix("MSG: ") for line in text.splitlines() if line.startswith("MSG: ")]
    assert deps == ["std_msgs/Header", "builtin_interfaces/Time",
                    "geometry_msgs/PoseWithCovariance", "geometry_msgs/Pose", "geometry_msgs/Point",
                    "geometry_msgs/Quaternion",
                    "geometry_msgs/TwistWithCovariance", "geometry_msgs/Twist",
                    "geometry_msgs/Vector3"]  # fmt: skip
    assert text.startswith("std_msgs/Header header\nstring child_frame_id\n")
    assert text.count("=" * 80 + "\n") == len(deps)


def test_the_project_types_come_from_the_msg_files() -> None:
    msg = (schemas.MSG_PACKAGE / "msg" / "ControllerStatus.msg").read_text(encoding="utf-8")
    assert msg == schemas.CONTROLLER_STATUS_MSG
    assert schemas.CONTROLLER_STATUS_SCHEMA.startswith(msg)
    for cls in MESSAGE_TYPES:  # every message class carries its schema text
        assert cls.schema_text.split("\n", 1)[0]
