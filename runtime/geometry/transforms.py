"""Rigid transforms as 4x4 matrices <-> (translation, quaternion qx qy qz qw), and pose interpolation (lerp + slerp).

Rotations go through `scipy.spatial.transform.Rotation` / `Slerp`; this module fixes the conventions (x, y, z, w
order, w >= 0, `T_a_b` 4x4) the recordings and the pose join use.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a 3x3 rotation matrix, with w >= 0."""
    return Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_quat(canonical=True)


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix of a quaternion (x, y, z, w); the quaternion is normalised first."""
    return Rotation.from_quat(np.asarray(q, dtype=np.float64)).as_matrix()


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
    """Spherical linear interpolation between unit quaternions (x, y, z, w) (shortest arc), alpha in [0, 1]."""
    return Slerp([0.0, 1.0], Rotation.from_quat(np.stack([q0, q1]).astype(np.float64)))(alpha).as_quat()


def interpolate_pose(T0: np.ndarray, T1: np.ndarray, alpha: float) -> np.ndarray:
    """Pose between T0 (alpha 0) and T1 (alpha 1): linear in translation, slerp in rotation."""
    T0, T1 = np.asarray(T0, dtype=np.float64), np.asarray(T1, dtype=np.float64)
    T = np.eye(4)
    T[:3, :3] = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([T0[:3, :3], T1[:3, :3]])))(alpha).as_matrix()
    T[:3, 3] = T0[:3, 3] + alpha * (T1[:3, 3] - T0[:3, 3])
    return T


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
