"""interfaces.layouts: the declarations give the codecs' offsets."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from interfaces import layouts
from interfaces.layouts import ODOMETRY, WRENCH, Fields
from interfaces.messages import VehicleState, Wrench, pack_state
from runtime import wirekernel


def test_fields_offsets_and_names() -> None:
    f = Fields(("a", ("x", "y")), ("b", 3), ("c", 1))
    assert (f.at("a"), f.at("b"), f.at("c"), f.size) == (0, 2, 5, 6)
    assert f["b"] == slice(2, 5)
    assert f.wire_names() == ("a.x", "a.y", "b[0]", "b[1]", "b[2]", "c[0]")
    with pytest.raises(ValueError, match="'a' is repeated"):
        Fields(("a", 1), ("a", 2))


def test_the_declared_offsets_find_each_field_in_encoded_payloads() -> None:
    eta = [1.0, 2.0, 3.0, 0.5, 0.5, 0.5, 0.5]
    nu = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]
    cov = np.arange(36.0)
    for frames in (("ned", "base_link_frd"), ("world", "b")):
        data = VehicleState(stamp_ns=7_000_000_001, eta=eta, nu=nu, frame_id=frames[0],
                            child_frame_id=frames[1], twist_covariance=cov).to_bytes()  # fmt: skip
        raws = tuple(f.encode() + b"\0" for f in frames)
        at = ODOMETRY.floats_at(raws)
        assert len(data) == ODOMETRY.size(raws)
        v = struct.unpack_from(f"<{ODOMETRY.floats.size}d", data, at)
        assert list(v[ODOMETRY.floats["pose.pose.position"]]) == eta[:3]
        assert list(v[ODOMETRY.floats["pose.pose.orientation"]]) == [*eta[4:], eta[3]]
        assert list(v[ODOMETRY.floats["twist.twist.linear"]]) == nu[:3]
        assert list(v[ODOMETRY.floats["twist.twist.angular"]]) == nu[3:]
        assert list(v[ODOMETRY.floats["twist.covariance"]]) == cov.tolist()
        assert struct.unpack_from("<iI", data, layouts.STAMP_AT) == (7, 1)
    tau = [1.0, -2.0, 3.0, -4.0, 5.0, -6.0]
    data = Wrench(stamp_ns=3, tau=tau).to_bytes()
    assert len(data) == WRENCH.size(WRENCH.default_strings) == wirekernel.WRENCH_SIZE
    assert list(struct.unpack_from("<6d", data, WRENCH.default_at("wrench.force"))) == tau
    assert len(pack_state(0, eta, nu)) == wirekernel.ODOMETRY_SIZE
