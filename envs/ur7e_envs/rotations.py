"""Rotation helpers of the controller and the tasks: matrices, quaternions, Euler angles.

Conventions: rotation matrices are ``3 x 3`` numpy arrays whose columns are the rotated frame's
axes in the world frame; quaternions are MuJoCo's ``(w, x, y, z)``; Euler angles are
``(roll, pitch, yaw)`` of ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.

Some helpers differ only in how they compute the same thing (``math`` or ``numpy``
trigonometry, ``math.acos`` of a clamped cosine or ``np.arccos`` of a clipped one): each task
keeps the one it was written with, so its trajectories stay bit for bit what they were.

Examples:
    >>> r = mat_from_euler_zyx([0.1, -0.2, 0.3])
    >>> np.round(euler_zyx(r), 6).tolist()
    [0.1, -0.2, 0.3]
    >>> round(rotation_angle_between(np.eye(3), yaw_mat(0.5)), 6)
    0.5
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

__all__ = [
    "axis_angle_mat",
    "euler_zyx",
    "mat_from_euler_zyx",
    "mat_to_quat",
    "pitch_quat",
    "quat_to_mat",
    "rotation_angle",
    "rotation_angle_between",
    "rotation_between",
    "top_down_mat",
    "yaw_mat",
    "yaw_quat",
]


def top_down_mat(yaw: float = 0.0) -> np.ndarray:
    """Rotation of a tool pointing straight down (-z), fingers closing along ``Rz(yaw) @ y``."""
    c, s = np.cos(yaw), np.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rz @ np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


def yaw_mat(yaw: float) -> np.ndarray:
    """``Rz(yaw)``, the rotation about the world z axis.

    Examples:
        >>> np.round(yaw_mat(math.pi / 2) @ [1.0, 0.0, 0.0], 6).tolist()
        [0.0, 1.0, 0.0]
    """
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_quat(yaw: float) -> np.ndarray:
    """Quaternion of ``Rz(yaw)``."""
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def pitch_quat(angle: float) -> np.ndarray:
    """Quaternion of ``Ry(angle)``, the rotation about the y axis."""
    return np.array([math.cos(angle / 2), 0.0, math.sin(angle / 2), 0.0])


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``(w, x, y, z)`` (``mju_quat2Mat``)."""
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, q)
    return m.reshape(3, 3)


def mat_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` of a rotation matrix (``mju_mat2Quat``).

    Examples:
        >>> mat_to_quat(np.eye(3)).tolist()
        [1.0, 0.0, 0.0, 0.0]
    """
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(r, dtype=np.float64).reshape(9))
    return q


def axis_angle_mat(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation by ``angle`` [rad] about the unit vector ``axis`` (through ``mju_axisAngle2Quat``)."""
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, axis, angle)
    return quat_to_mat(q)


def euler_zyx(r: np.ndarray) -> np.ndarray:
    """``(roll, pitch, yaw)`` of ``r = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.

    Examples:
        >>> np.round(euler_zyx(mat_from_euler_zyx([0.1, -0.2, 0.3])), 6).tolist()
        [0.1, -0.2, 0.3]
    """
    r = np.asarray(r)
    return np.array([np.arctan2(r[2, 1], r[2, 2]), np.arcsin(np.clip(-r[2, 0], -1.0, 1.0)),
                     np.arctan2(r[1, 0], r[0, 0])])


def mat_from_euler_zyx(rpy) -> np.ndarray:
    """``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` from ``(roll, pitch, yaw)``."""
    (cr, sr), (cp, sp), (cy, sy) = ((np.cos(a), np.sin(a)) for a in rpy)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def rotation_angle_between(mat_a: np.ndarray, mat_b: np.ndarray) -> float:
    """Angle of the relative rotation between two rotation matrices [rad]."""
    r = np.asarray(mat_a).T @ np.asarray(mat_b)
    return float(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)))


def rotation_angle(r: np.ndarray) -> float:
    """Angle of the rotation ``r`` [rad] (``math.acos`` of its clamped cosine).

    Examples:
        >>> round(rotation_angle(yaw_mat(-0.25)), 6)
        0.25
    """
    return float(math.acos(max(-1.0, min(1.0, (np.trace(r) - 1.0) / 2.0))))


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation matrix taking unit vector ``a`` onto unit vector ``b``.

    Examples:
        >>> np.round(rotation_between(np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])) @ [0, 0, 1], 6).tolist()
        [1.0, 0.0, 0.0]
    """
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        # half turn about any axis perpendicular to a
        p = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        k = np.cross(a, p)
        k /= np.linalg.norm(k)
        return 2.0 * np.outer(k, k) - np.eye(3)
    k = v / s
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * kx + (1.0 - c) * (kx @ kx)
