"""interfaces.validation: each check returns the checked value or names the field."""

from __future__ import annotations

import math

import numpy as np
import pytest

from interfaces import validation as v


def test_values_come_back_checked_and_read_only() -> None:
    a = v.vector([1, 2.5, 3], 3, "x")
    assert a.tolist() == [1.0, 2.5, 3.0] and not a.flags.writeable and a.dtype == np.float64
    q = v.pose7([0, 0, 0, 2e-7 + 1, 0, 0, 0], "eta")  # within tolerance: normalised
    assert q[3] == 1.0
    unit = [0.0, 0.0, 0.0, math.cos(0.1), math.sin(0.1), 0.0, 0.0]
    assert v.pose7(unit, "eta").tolist() == unit  # unit to machine precision: left as it is
    assert v.stamp(5, "s") == 5 and v.uint32(2**32 - 1, "n") == 2**32 - 1
    assert v.flags([True, np.bool_(False)], 2, "f") == (True, False)


@pytest.mark.parametrize(("call", "match"), [
    (lambda: v.vector([1.0, math.nan], 2, "W.tau"), "W.tau: expected finite numbers"),
    (lambda: v.pose7([0, 0, 0, 2, 0, 0, 0], "S.eta"), r"S.eta\[3:7\] \(quaternion\)"),
    (lambda: v.stamp(-1, "S.stamp_ns"), "S.stamp_ns: expected 0.."),
    (lambda: v.stamp(True, "S.stamp_ns"), "S.stamp_ns: expected an int of ns, got bool"),
    (lambda: v.uint64(2**64, "C.steps"), r"C.steps: expected 0..2\*\*64-1"),
    (lambda: v.flag(1, "C.singular"), "C.singular: expected a bool"),
    (lambda: v.flags([True], 2, "C.saturated"), "C.saturated: expected 2 bools, got 1"),
    (lambda: v.frame("n\x00ed", "S.frame_id"), "S.frame_id"),
    (lambda: v.finite("x", "C.eta_e"), "C.eta_e: expected a number"),
])  # fmt: skip
def test_bad_values_name_the_field(call: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        call()  # type: ignore[operator]
