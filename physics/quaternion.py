"""Unit-quaternion and rotation math (Fossen 2021, Ch. 2), scalar first:
q = [eta, eps1, eps2, eps3].

q is the body-to-NED rotation q_b^n throughout the project. On the wire (ROS messages) the order
is x, y, z, w; conversion happens only in the codecs.
"""

from __future__ import annotations

import math

import numpy as np

from interfaces.arrays import Mat3, Vec, Vec3
from interfaces.validation import QUAT_NORM_TOLERANCE

__all__ = [
    "check_unit_quaternion",
    "euler_from_quat",
    "quat_angle",
    "quat_conj",
    "quat_from_euler",
    "quat_multiply",
    "rotation_matrix",
    "skew",
]


def skew(v: Vec3) -> Mat3:
    """Skew-symmetric matrix S(v) with S(v) w = v x w (Fossen 2021, Eq. 2.10)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def quat_multiply(a: Vec, b: Vec) -> Vec:
    """Hamilton product a x b of two scalar-first quaternions (Fossen 2021, Eq. 2.57)."""
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_conj(q: Vec) -> Vec:
    """Conjugate q* = [eta, -eps]; the inverse of a unit quaternion."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def rotation_matrix(q: Vec) -> Mat3:
    """R(q) = I + 2 eta S(eps) + 2 S(eps)^2, body to NED (Fossen 2021, Eq. 2.72). q unit norm."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_from_euler(phi: float, theta: float, psi: float) -> Vec:
    """Unit quaternion from zyx Euler angles roll phi, pitch theta, yaw psi in rad
    (Fossen Eq. 2.83)."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def euler_from_quat(q: Vec) -> tuple[float, float, float]:
    """zyx Euler angles (phi, theta, psi) in rad from a unit quaternion; for display only.

    Pitch is clamped to +-pi/2; at exactly 90 deg pitch roll and yaw are not separable (the very
    gimbal lock the controller avoids by never using these angles).
    """
    w, x, y, z = (float(c) for c in q)
    phi = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2 * (w * y - x * z))))
    psi = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return phi, theta, psi


def quat_angle(q_a: Vec, q_b: Vec) -> float:
    """Smallest rotation angle in rad between two unit quaternions (0..pi), sign-invariant."""
    d = abs(float(np.dot(q_a, q_b)))
    return 2.0 * math.acos(min(1.0, d))


def check_unit_quaternion(q: Vec, name: str) -> Vec:
    """Return q normalised, or raise ValueError naming ``name`` if it is zero or far from unit
    norm."""
    # summed in a fixed order: np.dot goes to BLAS, whose order (and last bit) varies by build
    n = math.sqrt(float(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]))
    if abs(n - 1.0) > QUAT_NORM_TOLERANCE:
        msg = (
            f"{name}: expected a unit quaternion [w, x, y, z] (norm within "
            f"{QUAT_NORM_TOLERANCE} of 1), got norm {n:.6g}"
        )
        raise ValueError(msg)
    return q / n
