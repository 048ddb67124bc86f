"""Rotations: quaternion (w, x, y, z) body-to-NED, Euler angles (ZYX, eq. 7-8 of the paper).

The numba functions work on scalars so that the hot path allocates nothing; the NumPy wrappers
at the bottom are for tests, trim and output.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy", inline="always")
def quat_to_dcm(qw, qx, qy, qz):
    """Rotation matrix body->NED (row-major 9-tuple) of a unit quaternion."""
    ww, xx, yy, zz = qw * qw, qx * qx, qy * qy, qz * qz
    xy, xz, yz = qx * qy, qx * qz, qy * qz
    wx, wy, wz = qw * qx, qw * qy, qw * qz
    return (ww + xx - yy - zz, 2.0 * (xy - wz), 2.0 * (xz + wy),
            2.0 * (xy + wz), ww - xx + yy - zz, 2.0 * (yz - wx),
            2.0 * (xz - wy), 2.0 * (yz + wx), ww - xx - yy + zz)


@njit(cache=True, error_model="numpy")
def quat_to_euler_nb(qw, qx, qy, qz):
    """ZYX Euler angles (roll, pitch, yaw) in rad of a unit quaternion."""
    roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    s = 2.0 * (qw * qy - qz * qx)
    s = min(1.0, max(-1.0, s))
    pitch = math.asin(s)
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return roll, pitch, yaw


def quat_to_euler(q) -> np.ndarray:
    """ZYX Euler angles (roll, pitch, yaw) in rad; ``q`` is (..., 4) with w first."""
    q = np.asarray(q, dtype=float)
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    pitch = np.arcsin(np.clip(2.0 * (qw * qy - qz * qx), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return np.stack([roll, pitch, yaw], axis=-1)


def euler_to_quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of ZYX Euler angles in rad."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def dcm(q) -> np.ndarray:
    """3x3 rotation matrix body->NED of a quaternion (w, x, y, z)."""
    return np.array(quat_to_dcm(*[float(v) for v in q])).reshape(3, 3)


def euler_rates(euler, rates) -> np.ndarray:
    """Euler angle rates (rad/s) from body rates, eq. 8 of the paper."""
    phi, theta, _ = euler
    p, q, r = rates
    return np.array([
        p + q * math.sin(phi) * math.tan(theta) + r * math.cos(phi) * math.tan(theta),
        q * math.cos(phi) - r * math.sin(phi),
        (q * math.sin(phi) + r * math.cos(phi)) / math.cos(theta),
    ])
