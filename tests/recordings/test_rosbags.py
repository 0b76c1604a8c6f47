"""dp_hil_msgs is a ROS 2 interface package, and every type hash the recordings carry is what
rosbags, an independent implementation of RIHS01, computes."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, Literal

import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from interfaces.messages import MESSAGE_TYPES, MSG_PACKAGE
from recordings.channels import (
    CLOCK,
    LIVELINESS_EVENT,
    QOS_RELIABLE,
    QOS_TRANSIENT_LOCAL,
    RAW_SAMPLE,
    TYPE_HASHES,
)
from recordings.tf import TF_MESSAGE_SCHEMA, TF_MESSAGE_TYPE

SCHEMAS = {
    **{cls.ros_type: cls.schema_text for cls in MESSAGE_TYPES},
    **{t.name: t.schema_text for t in (LIVELINESS_EVENT, RAW_SAMPLE, CLOCK)},
    TF_MESSAGE_TYPE: TF_MESSAGE_SCHEMA,
}

JAZZY_PUBLISHED = {
    "nav_msgs/msg/Odometry": (
        "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
    ),
    "geometry_msgs/msg/PoseStamped": (
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
    ),
    "geometry_msgs/msg/WrenchStamped": (
        "RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77"
    ),
}
"""The public Jazzy hashes of the standard types."""


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_each_pinned_hash_is_what_rosbags_computes_from_the_schema_text(name: str) -> None:
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(SCHEMAS[name], name))
    assert store.hash_rihs01(name) == TYPE_HASHES[name]


def test_the_standard_types_hash_as_in_jazzy() -> None:
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    for name, h in JAZZY_PUBLISHED.items():
        assert TYPE_HASHES[name] == h == jazzy.hash_rihs01(name)
    for name in ("tf2_msgs/msg/TFMessage", "rosgraph_msgs/msg/Clock"):
        assert TYPE_HASHES[name] == jazzy.hash_rihs01(name)
    assert set(TYPE_HASHES) == set(SCHEMAS)


def test_dp_hil_msgs_is_a_ros2_interface_package_of_its_msg_files() -> None:
    msgs = sorted(p.name for p in (MSG_PACKAGE / "msg").glob("*.msg"))
    ours = sorted(n.split("/")[-1] + ".msg" for n in SCHEMAS if n.startswith("dp_hil_msgs/"))
    assert msgs == ours
    pkg = ET.parse(MSG_PACKAGE / "package.xml").getroot()
    assert pkg.get("format") == "3" and pkg.findtext("name") == "dp_hil_msgs"
    assert pkg.findtext("member_of_group") == "rosidl_interface_packages"
    assert {e.text for e in pkg.iter("buildtool_depend")} == {
        "ament_cmake", "rosidl_default_generators"}  # fmt: skip
    assert [e.text for e in pkg.iter("depend")] == ["std_msgs"]
    cmake = (MSG_PACKAGE / "CMakeLists.txt").read_text()
    assert "project(dp_hil_msgs)" in cmake
    m = re.search(r"rosidl_generate_interfaces\(\$\{PROJECT_NAME\}(.*?)\)", cmake, re.S)
    assert m is not None
    assert re.findall(r'"msg/(\w+\.msg)"', m.group(1)) == msgs
    assert "DEPENDENCIES std_msgs" in m.group(1)


def _rosbags_offered_qos(tmp: Path, version: Literal[8, 9]) -> dict[str, str]:
    """The ``offered_qos_profiles`` rosbags writes, per topic, into an MCAP bag of rosbag2's
    metadata ``version`` (9: Jazzy and later, policies by name; 8: Humble's integers)."""
    from mcap.reader import make_reader
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )
    from rosbags.rosbag2 import StoragePlugin, Writer

    infinite = QosTime(9223372036, 854775807)  # RMW_DURATION_INFINITE

    def qos(durability: QosDurability, depth: int) -> Qos:
        return Qos(QosHistory.KEEP_LAST, depth, QosReliability.RELIABLE, durability, infinite,
                   infinite, QosLiveliness.AUTOMATIC, infinite, False)  # fmt: skip

    store = get_typestore(Stores.ROS2_JAZZY)
    bag = tmp / f"v{version}"
    with Writer(bag, version=version, storage_plugin=StoragePlugin.MCAP) as w:
        for topic, q in (("/a", qos(QosDurability.VOLATILE, 10)),
                         ("/tf_static", qos(QosDurability.TRANSIENT_LOCAL, 1))):  # fmt: skip
            w.add_connection(topic, "std_msgs/msg/Empty", typestore=store, offered_qos_profiles=[q])
    (path,) = bag.glob("*.mcap")
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return {c.topic: c.metadata["offered_qos_profiles"] for c in summary.channels.values()}


def _yaml(text: str) -> Any:
    from ruamel.yaml import YAML

    return YAML(typ="safe").load(text)


def test_the_offered_qos_is_in_the_form_jazzy_writes(tmp_path: Path) -> None:
    """The recordings' QoS YAML is, as data, what rosbags writes for rosbag2 metadata version 9
    (rosbag2_storage/src/rosbag2_storage/qos.cpp encodes policy names from version 9 on, as
    Jazzy does, and reads them), and not Humble's integers (Humble's reader takes only those)."""
    jazzy = _rosbags_offered_qos(tmp_path, 9)
    humble = _rosbags_offered_qos(tmp_path, 8)
    assert _yaml(QOS_RELIABLE) == _yaml(jazzy["/a"])
    assert _yaml(QOS_TRANSIENT_LOCAL) == _yaml(jazzy["/tf_static"])
    assert _yaml(QOS_RELIABLE) != _yaml(humble["/a"])
    assert _yaml(humble["/a"])[0]["reliability"] == 1  # the form that is not ours
