"""The services' hot-path codecs (pack/unpack_state, pack/unpack_wrench) agree with the messages.

They must give the very bytes ``to_bytes`` gives, accept exactly what ``from_bytes`` accepts and
reject the rest with the same reason, whichever of their two paths (one ``struct`` call, or the
message classes) a payload takes.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from strategies import attitudes, pose, positions, stamps, vectors6

from interfaces.cdr import FlatCodec
from interfaces.errors import EncodingError, RejectReason
from interfaces.messages import (
    Setpoint,
    VehicleState,
    Wrench,
    pack_state,
    pack_wrench,
    unpack_state,
    unpack_wrench,
)


@settings(max_examples=300, deadline=None)
@given(stamps, positions, attitudes, vectors6)
def test_pack_state_is_to_bytes_and_unpack_state_is_from_bytes(
    stamp: int, p: list[float], rpy: tuple[float, float, float], nu: list[float]
) -> None:
    eta = pose(p, rpy)
    payload = pack_state(stamp, eta, nu)
    msg = VehicleState(stamp_ns=stamp, eta=eta, nu=nu)
    assert payload == msg.to_bytes()
    got_stamp, got_eta, got_nu = unpack_state(payload)
    back = VehicleState.from_bytes(payload)
    assert got_stamp == back.stamp_ns == stamp
    assert got_eta == back.eta.tolist() and got_nu == back.nu.tolist() == nu


@settings(max_examples=300, deadline=None)
@given(stamps, vectors6)
def test_pack_wrench_is_to_bytes_and_unpack_wrench_is_from_bytes(
    stamp: int, tau: list[float]
) -> None:
    payload = pack_wrench(stamp, tau)
    assert payload == Wrench(stamp_ns=stamp, tau=tau).to_bytes()
    assert unpack_wrench(payload) == (stamp, tuple(tau))


def test_states_off_the_one_call_path_decode_as_the_message_does() -> None:
    eta, nu = pose([1.0, -2.0, 3.0], (0.1, 0.2, 0.3)), [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]
    other_frames = VehicleState(stamp_ns=7, eta=eta, nu=nu, frame_id="map", child_frame_id="base")
    with_cov = VehicleState(stamp_ns=7, eta=eta, nu=nu, pose_covariance=np.arange(36.0),
                            twist_covariance=-np.arange(36.0))  # fmt: skip
    for msg in (other_frames, with_cov):
        stamp, got_eta, got_nu = unpack_state(msg.to_bytes())
        assert (stamp, got_eta, got_nu) == (7, msg.eta.tolist(), msg.nu.tolist())
    # a quaternion a little off unit norm is normalised on both paths, as the message does
    q = np.array(eta[3:]) * (1 + 1e-7)
    raw = bytearray(pack_state(7, eta, nu))
    struct.pack_into("<4d", raw, 44 + 3 * 8, q[1], q[2], q[3], q[0])
    assert unpack_state(bytes(raw))[1] == VehicleState.from_bytes(bytes(raw)).eta.tolist()
    # -0.0 in a covariance is not the zero the fast path compares with: the slow path takes it
    raw = bytearray(pack_state(7, eta, nu))
    struct.pack_into("<d", raw, 44 + 7 * 8, -0.0)
    assert unpack_state(bytes(raw))[1:] == (VehicleState.from_bytes(bytes(raw)).eta.tolist(), nu)


@pytest.mark.parametrize("field", [0, 3, 6, 7, 42, 43, 48, 49, 84])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_value_in_any_odometry_field_is_rejected_like_from_bytes(
    field: int, bad: float
) -> None:
    raw = bytearray(pack_state(5, pose([1.0, 2.0, 3.0], (0.0, 0.5, 0.0)), [0.0] * 6))
    struct.pack_into("<d", raw, 44 + 8 * field, bad)
    with pytest.raises(EncodingError) as fast:
        unpack_state(bytes(raw))
    with pytest.raises(EncodingError) as slow:
        VehicleState.from_bytes(bytes(raw))
    assert fast.value.reason == slow.value.reason == RejectReason.NON_FINITE
    assert str(fast.value) == str(slow.value)


def test_hostile_payloads_get_the_reason_from_bytes_gives() -> None:
    good_state = pack_state(5, pose([0.0, 0.0, 1.0], (0.0, 0.0, 0.0)), [0.0] * 6)
    good_wrench = pack_wrench(5, [1.0] * 6)
    setpoint = Setpoint(stamp_ns=1, eta_d=pose([0.0, 0.0, 1.0], (0.0, 0.0, 0.0))).to_bytes()
    zero_q = bytearray(good_state)
    struct.pack_into("<4d", zero_q, 44 + 24, 0.0, 0.0, 0.0, 0.0)
    bad_stamp = bytearray(good_wrench)
    struct.pack_into("<i", bad_stamp, 4, -1)
    rng = np.random.default_rng(3)
    cases = [good_state[:-1], good_state + b"\x00" * 5, good_wrench, setpoint, bytes(zero_q),
             b"", b"\x01\x00\x00\x00" + good_state[4:], rng.bytes(724)]  # fmt: skip
    for data in cases:
        with pytest.raises(EncodingError) as fast:
            unpack_state(data)
        with pytest.raises(EncodingError) as slow:
            VehicleState.from_bytes(data)
        assert fast.value.reason == slow.value.reason, data[:16]
    for data in [good_wrench[:-3], good_state, bytes(bad_stamp), good_wrench + b"\x01"]:
        with pytest.raises(EncodingError) as fast:
            unpack_wrench(data)
        with pytest.raises(EncodingError) as slow:
            Wrench.from_bytes(data)
        assert fast.value.reason == slow.value.reason, data[:16]


def test_encoders_refuse_what_the_messages_refuse() -> None:
    eta = pose([0.0, 0.0, 1.0], (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="nu"):
        pack_state(1, eta, [0.0, 0.0, math.nan, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="stamp_ns"):
        pack_state(-1, eta, [0.0] * 6)
    with pytest.raises(ValueError, match="quaternion"):
        pack_state(1, [0.0, 0.0, 1.0, 0.5, 0.0, 0.0, 0.0], [0.0] * 6)
    with pytest.raises(ValueError, match="tau"):
        pack_wrench(1, [0.0, math.inf, 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="stamp_ns"):
        pack_wrench(2**80, [0.0] * 6)
    # a quaternion within tolerance of unit norm is normalised, as VehicleState does
    near = [0.0, 0.0, 1.0, 1.0 + 1e-9, 0.0, 0.0, 0.0]
    assert (
        pack_state(1, near, [0.0] * 6)
        == VehicleState(stamp_ns=1, eta=near, nu=[0.0] * 6).to_bytes()
    )


def test_a_fixed_layout_refuses_zero_runs_that_overlap_or_overrun() -> None:
    codec = FlatCodec("x/msg/X", ("header.frame_id",), ("a", "b", "c", "d"))
    with pytest.raises(ValueError, match="zeros"):
        codec.fixed((b"f\x00",), zeros=((0, 2), (1, 2)))
    with pytest.raises(ValueError, match="zeros"):
        codec.fixed((b"f\x00",), zeros=((3, 2),))
    layout = codec.fixed((b"f\x00",), zeros=((1, 2),))
    payload = layout.pack(3, (1.0, 4.0))
    assert codec.decode(payload) == (3, ("f",), (1.0, 0.0, 0.0, 4.0))
    assert layout.unpack(payload) == (3, (1.0, 4.0))
