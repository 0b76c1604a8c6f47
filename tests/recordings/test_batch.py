"""The replay's batch decoder gives exactly what the services' strict decoder gives."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from interfaces.errors import EncodingError, RejectReason
from interfaces.messages import VehicleState, Wrench
from recordings.batch import decode_states, decode_wrench_taus
from recordings.mcap_scan import by_topic, scan_mcap


def _strict(data: bytes) -> VehicleState | EncodingError:
    try:
        return VehicleState.from_bytes(data)
    except EncodingError as e:
        return e


def test_every_reference_state_decodes_as_from_bytes(reference_files: list[Path]) -> None:
    for path in reference_files:
        payloads: list[bytes] = []
        scan_mcap(
            path,
            by_topic({"/hil/bluerov2/state": lambda lt, pt, d, i, out=payloads: out.append(d)}),
        )
        got = decode_states(payloads)
        assert len(got) == len(payloads) > 2000
        for p, g in zip(payloads, got, strict=True):
            ref = VehicleState.from_bytes(p)
            assert isinstance(g, VehicleState)
            assert g == ref and g.stamp_ns == ref.stamp_ns
            assert np.array_equal(g.eta, ref.eta) and np.array_equal(g.nu, ref.nu)
            assert not g.eta.flags.writeable and not g.nu.flags.writeable


def _state(
    k: int, q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0), **kw: object
) -> bytes:
    return VehicleState(
        stamp_ns=k * 10_000_000, eta=[0.1 * k, -0.2, 0.3, *q], nu=np.arange(6.0) * k, **kw
    ).to_bytes()  # type: ignore[arg-type]


def _with_floats(data: bytes, index: int, value: float) -> bytes:
    """``data`` with float64 number ``index`` of the Odometry block replaced."""
    off = len(data) - 85 * 8 + 8 * index
    return data[:off] + struct.pack("<d", value) + data[off + 8 :]


def test_payloads_off_the_fast_path_go_through_the_strict_decoder() -> None:
    good = [_state(k) for k in range(5)]
    q_off = _with_floats(_state(5), 6, 1.0 + 3e-13)  # w slightly off unit: normalised
    q_far = _with_floats(_state(6), 6, 1.5)  # far from unit: rejected
    nan = _with_floats(_state(7), 0, float("nan"))
    cov = VehicleState(
        stamp_ns=1, eta=[0, 0, 0, 1, 0, 0, 0], nu=np.zeros(6), pose_covariance=np.eye(6).ravel()
    ).to_bytes()
    other_frame = VehicleState(
        stamp_ns=2, eta=[0, 0, 0, 1, 0, 0, 0], nu=np.zeros(6), frame_id="world"
    ).to_bytes()
    truncated = _state(8)[:-3]
    padded = _state(9) + b"\x00\x00"
    bad_header = b"\x00\x00\x00\x00" + _state(10)[4:]
    neg_stamp = _state(11)[:4] + struct.pack("<i", -3) + _state(11)[8:]
    wrench = Wrench(stamp_ns=5, tau=np.ones(6)).to_bytes()
    payloads = [
        *good,
        q_off,
        q_far,
        nan,
        cov,
        other_frame,
        truncated,
        padded,
        bad_header,
        neg_stamp,
        wrench,
        *good,
    ]
    got = decode_states(payloads)
    for p, g in zip(payloads, got, strict=True):
        ref = _strict(p)
        assert type(g) is type(ref)
        if isinstance(ref, EncodingError):
            assert isinstance(g, EncodingError) and g.reason == ref.reason
        else:
            assert g == ref
            assert np.array_equal(g.eta, ref.eta)  # type: ignore[union-attr]
    assert isinstance(got[6], EncodingError) and got[6].reason is RejectReason.BAD_QUATERNION
    assert isinstance(got[7], EncodingError) and got[7].reason is RejectReason.NON_FINITE
    assert isinstance(got[5], VehicleState) and got[5].eta[3] != 1.0 + 3e-13  # normalised
    assert decode_states([]) == []


def test_wrench_batch_matches_the_strict_decoder() -> None:
    ws = [Wrench(stamp_ns=k * 1000, tau=np.arange(6.0) - k) for k in range(20)]
    payloads = [w.to_bytes() for w in ws]
    payloads.insert(3, payloads[3][:-1])  # truncated: rejected
    payloads.insert(7, Wrench(stamp_ns=77, tau=np.ones(6), frame_id="other").to_bytes())
    stamps, tau, rejected = decode_wrench_taus(payloads)
    assert rejected == 1
    expected = [*ws[:6], Wrench(stamp_ns=77, tau=np.ones(6)), *ws[6:]]
    assert stamps.tolist() == [w.stamp_ns for w in expected]
    np.testing.assert_array_equal(tau, np.array([w.tau for w in expected]))
    s0, t0, r0 = decode_wrench_taus([])
    assert (len(s0), t0.shape, r0) == (0, (0, 6), 0)
    with pytest.raises(EncodingError):
        Wrench.from_bytes(payloads[3])
