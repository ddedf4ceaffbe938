"""Quaternion helpers (w, x, y, z), for scripted end-effector targets."""

from __future__ import annotations

import numpy as np


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product ``a * b`` of quaternions in (w, x, y, z) order."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def quat_axis_angle(axis, degrees: float) -> np.ndarray:
    """Rotation of ``degrees`` about ``axis`` as a unit quaternion (w, x, y, z)."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    half = np.deg2rad(degrees) / 2
    return np.concatenate([[np.cos(half)], np.sin(half) * axis])


def yaw_quat(degrees: float) -> np.ndarray:
    """Rotation about the world z axis."""
    return quat_axis_angle([0.0, 0.0, 1.0], degrees)
