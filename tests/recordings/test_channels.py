"""Keys to channels: the type table, topics, raw-sample channels, the cheap stamp read."""

from __future__ import annotations

import numpy as np

from interfaces.keys import Keys
from interfaces.messages import (
    BridgeStatus,
    ControllerInput,
    ControllerStatus,
    Setpoint,
    ThrusterCommand,
    VehicleState,
    Wrench,
)
from recordings.channels import (
    CDR,
    RAW_SAMPLE,
    ROS2MSG,
    TYPE_HASHES,
    channel_spec,
    decode_raw_sample,
    encode_raw_sample,
    key_of_topic,
    message_types,
    stamp_ns_of,
    topic_of_key,
)


def test_every_key_of_the_contract_has_its_message_type() -> None:
    k = Keys("a/b")
    assert message_types(k) == {
        "a/b/state": VehicleState,
        "a/b/wrench": Wrench,
        "a/b/plant/applied_wrench": Wrench,
        "a/b/plant/truth": VehicleState,
        "a/b/setpoint": Setpoint,
        "a/b/controller/status": ControllerStatus,
        "a/b/thrusters": ThrusterCommand,
        "a/b/bridge/status": BridgeStatus,
        "a/b/controller/input": ControllerInput,
    }


def test_typed_and_raw_channels() -> None:
    types = message_types(Keys())
    s = channel_spec("hil/bluerov2/state", types)
    assert (s.topic, s.schema_name, s.schema_encoding, s.message_encoding, s.stamped) == (
        "/hil/bluerov2/state",
        "nav_msgs/msg/Odometry",
        ROS2MSG,
        CDR,
        True,
    )
    assert s.schema_text == VehicleState.schema_text
    r = channel_spec("hil/bluerov2/custom/thing", types)
    assert (r.topic, r.schema_name, r.schema_encoding, r.schema_text, r.message_encoding) == (
        "/hil/bluerov2/custom/thing",
        "dp_hil_msgs/msg/RawSample",
        ROS2MSG,
        RAW_SAMPLE.schema_text,
        CDR,
    )
    assert not r.stamped
    assert s.type_hash == TYPE_HASHES["nav_msgs/msg/Odometry"]
    assert r.type_hash == TYPE_HASHES["dp_hil_msgs/msg/RawSample"]
    wrapped = encode_raw_sample("hil/bluerov2/custom/thing", b"\x00\xffreset")
    assert decode_raw_sample(wrapped) == ("hil/bluerov2/custom/thing", b"\x00\xffreset")
    assert topic_of_key("x/y") == "/x/y" and topic_of_key("/x/y") == "/x/y"
    assert key_of_topic("/x/y") == "x/y" and key_of_topic("x/y") == "x/y"


def test_stamp_is_read_from_the_header_bytes_only() -> None:
    w = Wrench(stamp_ns=12_345_678_901, tau=np.arange(6.0))
    assert stamp_ns_of(w.to_bytes(), -1) == 12_345_678_901
    st = VehicleState(stamp_ns=0, eta=[0, 0, 0, 1, 0, 0, 0], nu=np.zeros(6))
    assert stamp_ns_of(st.to_bytes(), -1) == 0
    assert stamp_ns_of(b"\x00\x01\x00\x00\x01", 99) == 99  # too short
    assert stamp_ns_of(b"\x00\x00" + w.to_bytes()[2:], 99) == 99  # big-endian CDR: not ours
    bad_nanosec = w.to_bytes()[:8] + (2_000_000_000).to_bytes(4, "little") + w.to_bytes()[12:]
    assert stamp_ns_of(bad_nanosec, 7) == 7
    negative = w.to_bytes()[:4] + (-5).to_bytes(4, "little", signed=True) + w.to_bytes()[8:]
    assert stamp_ns_of(negative, 7) == 7
