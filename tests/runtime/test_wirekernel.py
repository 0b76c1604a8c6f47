"""The compiled readers and writers of the two hot messages agree with the Python codecs.

``runtime.wirekernel`` may say "not this layout" more often than the Python one-call path
(the caller then takes the general path), but whenever it reads or writes, it must give exactly
what ``unpack_state`` / ``unpack_wrench`` read and ``pack_state`` / ``pack_wrench`` write.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from fuzz import hostile
from hypothesis import given, settings
from strategies import attitudes, pose, positions, stamps, vectors6

from interfaces import layouts, validation
from interfaces.cdr import MAX_STAMP_NS
from interfaces.errors import EncodingError, RejectReason
from interfaces.messages import Wrench, pack_state, pack_wrench, unpack_state, unpack_wrench
from runtime import wirekernel


@settings(max_examples=300, deadline=None)
@given(stamps, positions, attitudes, vectors6)
def test_odometry_writer_and_reader_are_pack_state_and_unpack_state(
    stamp: int, p: list[float], rpy: tuple[float, float, float], nu: list[float]
) -> None:
    eta = pose(p, rpy)
    x = np.array(eta + nu)
    out = wirekernel.odometry_bytes(stamp, x)
    w, qx, qy, qz = eta[3:]
    if abs(w * w + qx * qx + qy * qy + qz * qz - 1.0) <= wirekernel.UNIT_EPS:
        assert out.tobytes() == pack_state(stamp, eta, nu)
    else:  # pack_state would normalise through VehicleState: the compiled writer declines
        assert out.size == 0
    payload = pack_state(stamp, eta, nu)
    got_stamp, v = wirekernel.odometry_values(payload)
    ref_stamp, ref_eta, ref_nu = unpack_state(payload)
    assert got_stamp == ref_stamp == stamp
    assert v[[0, 1, 2, 7, 8, 9, 10, 11, 12]].tolist() == ref_eta[:3] + ref_nu
    raw = np.frombuffer(payload, "<f8", 7, 44)  # the pose as it is on the wire: x y z qx qy qz qw
    assert v[3:7].tolist() == [raw[6], raw[3], raw[4], raw[5]]


@settings(max_examples=300, deadline=None)
@given(stamps, vectors6)
def test_wrench_writer_and_reader_are_pack_wrench_and_unpack_wrench(
    stamp: int, tau: list[float]
) -> None:
    out = wirekernel.wrench_bytes(stamp, np.array(tau))
    assert out.tobytes() == pack_wrench(stamp, tau) == Wrench(stamp_ns=stamp, tau=tau).to_bytes()
    got_stamp, t = wirekernel.wrench_values(out.tobytes())
    assert (got_stamp, tuple(t.tolist())) == unpack_wrench(out.tobytes())


def test_writers_decline_what_the_python_codecs_would_not_write_in_one_call() -> None:
    x = np.zeros(13)
    x[3] = 1.0
    assert wirekernel.odometry_bytes(-1, x).size == 0
    assert wirekernel.odometry_bytes(MAX_STAMP_NS + 1, x).size == 0
    for i, bad in ((0, math.nan), (8, math.inf), (3, 1.0 + 1e-9)):
        y = x.copy()
        y[i] = bad
        assert wirekernel.odometry_bytes(5, y).size == 0
    assert wirekernel.wrench_bytes(5, np.array([0, 0, math.nan, 0, 0, 0.0])).size == 0
    assert wirekernel.wrench_bytes(-3, np.zeros(6)).size == 0


@pytest.mark.parametrize("kind", ["state", "wrench"])
def test_readers_never_accept_what_the_python_decoders_reject_nor_read_it_differently(
    kind: str,
) -> None:
    n_read = 0
    for payload, _label in hostile(kind, 3000, seed=11):
        py_read = wirekernel.odometry_values if kind == "state" else wirekernel.wrench_values
        stamp, v = py_read(payload)
        try:
            ref = unpack_state(payload) if kind == "state" else unpack_wrench(payload)
        except EncodingError as e:
            # a bad quaternion: the reader leaves that check to its caller
            if kind == "state" and stamp >= 0:
                assert e.reason is RejectReason.BAD_QUATERNION
                assert abs(math.hypot(*v[3:7].tolist()) - 1.0) > 1e-3
                continue
            assert stamp == -1, payload.hex()
            continue
        if stamp < 0:
            continue  # declined: the caller decodes it the general way
        n_read += 1
        assert stamp == ref[0]
        if kind == "wrench":
            assert tuple(v.tolist()) == ref[1]
        else:
            assert v[[0, 1, 2]].tolist() == ref[1][:3] and v[7:].tolist() == ref[2]
    # the hostile set has valid payloads in the usual layout, and they were read
    assert n_read > 100


def test_literals_and_constants_match_the_declarations_and_a_mismatch_is_refused(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    wirekernel.check_constants()
    declared = layouts.ODOMETRY
    twist_first = layouts.Fields(*[(n, declared.floats[n].stop - declared.floats.at(n))
                                   for n in declared.floats.names()[::-1]])  # fmt: skip
    monkeypatch.setattr(layouts, "ODOMETRY", dataclasses.replace(declared, floats=twist_first))
    with pytest.raises(RuntimeError, match=r"python -m runtime\.codegen"):
        wirekernel.check_constants()
    monkeypatch.setattr(layouts, "ODOMETRY", declared)
    monkeypatch.setattr(validation, "UNIT_EPS", 1e-14)
    with pytest.raises(RuntimeError, match="UNIT_EPS"):
        wirekernel.check_constants()


class _Stale:
    """A compiled function whose cached code is stale until recompiled (or for good)."""

    def __init__(self, *, fixable: bool) -> None:
        self.fresh, self.fixable, self.recompiled = False, fixable, 0

    def recompile(self) -> None:
        self.recompiled += 1
        self.fresh = self.fixable


def test_refresh_recompiles_stale_code_and_refuses_code_that_still_disagrees(
    caplog: pytest.LogCaptureFixture,
) -> None:
    ok = _Stale(fixable=True)
    ok.fresh = True
    wirekernel.refresh(ok, lambda: ok.fresh, "f")
    assert ok.recompiled == 0
    stale = _Stale(fixable=True)
    wirekernel.refresh(stale, lambda: stale.fresh, "f")
    assert stale.recompiled == 1 and "predates runtime/wirekernel.py" in caplog.text
    broken = _Stale(fixable=False)
    with pytest.raises(RuntimeError, match="even after recompiling"):
        wirekernel.refresh(broken, lambda: broken.fresh, "f")


def test_the_services_probes_catch_a_compiled_path_that_differs(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from dp_service import kernel as dp_kernel
    from plant_service import kernel as plant_kernel

    assert dp_kernel._answer_agrees() and plant_kernel._lockstep_agrees()
    real_dp, real_plant = dp_kernel.answer_odometry, plant_kernel.lockstep_period

    def dp_off_by_a_bit(*args: object) -> tuple[np.ndarray, np.ndarray]:
        S, payload = real_dp(*args)
        payload = payload.copy()
        payload[-1] ^= 1  # the last bit of tau[5]
        return S, payload

    def plant_declines(*args: object) -> tuple[np.ndarray, np.ndarray]:
        r, _ = real_plant(*args)
        return r, np.zeros(0, dtype=np.uint8)

    monkeypatch.setattr(dp_kernel, "answer_odometry", dp_off_by_a_bit)
    monkeypatch.setattr(plant_kernel, "lockstep_period", plant_declines)
    assert not dp_kernel._answer_agrees()
    assert not plant_kernel._lockstep_agrees()
