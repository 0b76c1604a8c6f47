"""Hypothesis strategies and helpers shared by the codec tests: states and wrenches as the
services send them (finite, bounded values; stamps in the ROS 2 time range)."""

from __future__ import annotations

import math

from hypothesis import strategies as st

from interfaces.cdr import MAX_STAMP_NS
from physics.quaternion import quat_from_euler

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)
stamps = st.integers(min_value=0, max_value=MAX_STAMP_NS)
angles = st.floats(min_value=-math.pi, max_value=math.pi)
positions = st.lists(finite, min_size=3, max_size=3)
attitudes = st.tuples(angles, angles, angles)
"""roll, pitch, yaw, rad."""
vectors6 = st.lists(finite, min_size=6, max_size=6)


def pose(p: list[float], rpy: tuple[float, float, float]) -> list[float]:
    """[x, y, z, qw, qx, qy, qz] of a position and roll, pitch, yaw (rad)."""
    return [*p, *quat_from_euler(*rpy).tolist()]
