"""Rigid transforms as 4x4 matrices <-> (translation, quaternion qx qy qz qw), and pose interpolation (lerp + slerp)."""

from __future__ import annotations

import math

import numpy as np


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a 3x3 rotation matrix, with w >= 0 (Shepperd's method, stable near 180 deg)."""
    R = np.asarray(R, dtype=np.float64)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    q = np.asarray(q, dtype=np.float64)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix of a quaternion (x, y, z, w); the quaternion is normalised first."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def pose_to_tq(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split a 4x4 transform into translation (3,) and quaternion (x, y, z, w)."""
    T = np.asarray(T, dtype=np.float64)
    return T[:3, 3].copy(), quat_from_matrix(T[:3, :3])


def tq_to_pose(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """4x4 transform from translation (3,) and quaternion (x, y, z, w)."""
    T = np.eye(4)
    T[:3, :3] = matrix_from_quat(q)
    T[:3, 3] = np.asarray(t, dtype=np.float64)
    return T


def slerp(q0: np.ndarray, q1: np.ndarray, alpha: float) -> np.ndarray:
    """Spherical linear interpolation between unit quaternions (shortest arc), alpha in [0, 1]."""
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    dot = float(np.dot(q0, q1))
    if dot < 0:
        q1, dot = -q1, -dot
    if dot > 0.9995:  # nearly parallel: lerp is exact to rounding and avoids dividing by sin(~0)
        q = q0 + alpha * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(min(dot, 1.0))
    return (np.sin((1 - alpha) * theta) * q0 + np.sin(alpha * theta) * q1) / np.sin(theta)


def interpolate_pose(T0: np.ndarray, T1: np.ndarray, alpha: float) -> np.ndarray:
    """Pose between T0 (alpha 0) and T1 (alpha 1): linear in translation, slerp in rotation."""
    t0, q0 = pose_to_tq(T0)
    t1, q1 = pose_to_tq(T1)
    return tq_to_pose(t0 + alpha * (t1 - t0), slerp(q0, q1, alpha))


def pose_tq_with_hint(T: np.ndarray, hint: tuple | None) -> tuple[np.ndarray, np.ndarray]:
    """(t, q) of T, reusing `hint` (the (t, q) a reader decoded T from) when it reproduces T exactly.

    matrix -> quaternion -> matrix is not bit-exact, so a recording converted to another format keeps the quaternion
    it was stored with.
    """
    if hint is not None:
        t, q = (np.asarray(v, dtype=np.float64) for v in hint)
        if np.array_equal(tq_to_pose(t, q), np.asarray(T, dtype=np.float64)):
            return t, q
    return pose_to_tq(T)


def T_from_xy_yaw(x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
    """Planar pose (x, y, yaw about z up) as a 4x4 transform `T_parent_child`."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = [x_m, y_m]
    return T
