"""The TFMessage encoder against mcap-ros2-support's decoder, and the frame tree's rotations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory

from interfaces.messages import VehicleState
from physics.quaternion import quat_from_euler, rotation_matrix
from recordings.tf import (
    FLU_BODY_FRAME,
    MAP_FRAME,
    Q_FRD_FLU,
    Q_MAP_NED,
    TF_MESSAGE_SCHEMA,
    TF_MESSAGE_TYPE,
    Transform,
    body_transform,
    encode_tf_message,
    static_transforms,
)


def _decode(data: bytes):  # type: ignore[no-untyped-def]
    schema = Schema(id=1, name=TF_MESSAGE_TYPE, encoding="ros2msg", data=TF_MESSAGE_SCHEMA.encode())
    dec = DecoderFactory().decoder_for("cdr", schema)
    assert dec is not None
    return dec(data)


def _matrix(q_xyzw: tuple[float, float, float, float]) -> np.ndarray:
    x, y, z, w = q_xyzw
    return rotation_matrix(np.array([w, x, y, z]))


def test_tf_message_decodes_with_the_ros2_decoder_field_for_field() -> None:
    ts = [
        Transform(1_500_000_001, "ned", "base_link_frd", (1.25, -2.5, 3.0), (0.1, 0.2, 0.3, 0.927)),
        Transform(7, "a", "bb", (0.0, 0.0, -1e-300), (0.0, 0.0, 0.0, 1.0)),
        Transform(0, "", "ccc", (1e6, 2.0, 3.0), Q_MAP_NED),
    ]
    data = encode_tf_message(ts)
    assert data[:4] == b"\x00\x01\x00\x00"
    msg = _decode(data)
    assert len(msg.transforms) == 3
    for t, m in zip(ts, msg.transforms, strict=True):
        assert m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec == t.stamp_ns
        assert m.header.frame_id == t.frame_id
        assert m.child_frame_id == t.child_frame_id
        tr, rot = m.transform.translation, m.transform.rotation
        assert (tr.x, tr.y, tr.z) == t.translation
        assert (rot.x, rot.y, rot.z, rot.w) == t.rotation


def test_empty_tf_message_and_bad_fields() -> None:
    assert len(_decode(encode_tf_message([])).transforms) == 0
    with pytest.raises(ValueError, match=r"transforms\[0\].header.frame_id"):
        encode_tf_message([Transform(0, "a\x00b", "c", (0, 0, 0), (0, 0, 0, 1))])
    with pytest.raises(ValueError, match=r"transforms\[0\].stamp_ns: expected >= 0, got -1"):
        encode_tf_message([Transform(-1, "a", "c", (0, 0, 0), (0, 0, 0, 1))])


def test_map_to_ned_turns_north_east_down_into_enu() -> None:
    r = _matrix(Q_MAP_NED)
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-15)  # north is ENU +y
    np.testing.assert_allclose(r @ [0, 1, 0], [1, 0, 0], atol=1e-15)  # east is ENU +x
    np.testing.assert_allclose(r @ [0, 0, 1], [0, 0, -1], atol=1e-15)  # down is -z (z up)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-15)
    # a vehicle level in NED has its FRD z axis pointing down in the z-up display frame
    q_level = quat_from_euler(0.0, 0.0, 0.0)
    down_in_map = r @ rotation_matrix(q_level) @ [0, 0, 1]
    np.testing.assert_allclose(down_in_map, [0, 0, -1], atol=1e-15)


def test_flu_body_frame_is_frd_turned_about_x() -> None:
    r = _matrix(Q_FRD_FLU)  # base_link (FLU) vectors into base_link_frd
    np.testing.assert_allclose(r @ [1, 0, 0], [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(r @ [0, 1, 0], [0, -1, 0], atol=1e-15)  # left = -starboard
    np.testing.assert_allclose(r @ [0, 0, 1], [0, 0, -1], atol=1e-15)  # up = -down
    # chained: map <- ned <- frd <- flu, level vehicle: FLU up is display up
    up = _matrix(Q_MAP_NED) @ r @ [0, 0, 1]
    np.testing.assert_allclose(up, [0, 0, 1], atol=1e-15)


def test_static_and_body_transforms_from_a_state() -> None:
    q = quat_from_euler(0.1, math.radians(90.0), -0.3)
    st = VehicleState(stamp_ns=42_000_000, eta=[1.0, 2.0, 3.0, *q], nu=np.zeros(6))
    tf_map, tf_body = static_transforms(st.stamp_ns)
    assert (tf_map.frame_id, tf_map.child_frame_id, tf_map.rotation) == (
        MAP_FRAME,
        "ned",
        Q_MAP_NED,
    )
    assert (tf_body.frame_id, tf_body.child_frame_id) == ("base_link_frd", FLU_BODY_FRAME)
    b = body_transform(st)
    assert (b.stamp_ns, b.frame_id, b.child_frame_id) == (42_000_000, "ned", "base_link_frd")
    assert b.translation == (1.0, 2.0, 3.0)
    assert b.rotation == (st.eta[4], st.eta[5], st.eta[6], st.eta[3])
    np.testing.assert_allclose(_matrix(b.rotation), rotation_matrix(st.eta[3:]), atol=1e-15)
