"""Pose join: interpolation at the frame stamp (lerp + slerp) through T_base_cam; no extrapolation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.errors import PoseError
from runtime.frames.frame import Frame
from runtime.poses.poses import OutsideHistory, PoseJoin, PoseSource, history_from_ns, pose_inside
from runtime.sources.source import FrameSource


def _T(yaw: float, x: float, y: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    T[:2, 3] = x, y
    return T


def test_interpolates_translation_linearly_and_rotation_by_slerp() -> None:
    poses = PoseSource([(0.0, _T(0.0, 0.0)), (1.0, _T(math.pi / 2, 2.0, 1.0))])
    mid = poses.pose_at(0.25)
    assert np.allclose(mid[:3, 3], [0.5, 0.25, 0.0])
    assert np.allclose(mid, _T(math.pi / 8, 0.5, 0.25), atol=1e-12)  # a quarter of the 90 deg turn


def test_exact_samples_come_back_unchanged_and_outside_raises() -> None:
    T1 = _T(0.7, 1.0)
    poses = PoseSource([(1.0, _T(0.0, 0.0)), (2.0, T1)], name="odom")
    assert np.array_equal(poses.pose_at(2.0), T1)
    with pytest.raises(PoseError, match=r"odom: no pose at t=2.500000 s.*\[1.000000, 2.000000\].*never extrapolated"):
        poses.pose_at(2.5)
    with pytest.raises(PoseError, match="no pose at t=0.500000"):
        poses.pose_at(0.5)
    with pytest.raises(PoseError, match="stamps must increase"):
        poses.add(1.5, T1)


class _Stamps(FrameSource):
    def __init__(self, stamps: list[float]) -> None:
        self.stamps = list(stamps)

    def read(self, timeout_s: float = 1.0) -> Frame:
        from runtime.errors import EndOfStream

        if not self.stamps:
            raise EndOfStream("done")
        return Frame(rgb=np.zeros((2, 2, 3), np.uint8), depth_m=np.ones((2, 2), np.float32), K=np.eye(3),
                     stamp_s=self.stamps.pop(0), depth_scale_m=0.001)


def test_recorded_samples_are_sorted_and_a_repeated_stamp_keeps_the_first() -> None:
    """A bag's /tf or odometry in arrival order: out of order, one stamp twice (the second copy is dropped)."""
    first, second, later = _T(0.1, 1.0), _T(0.2, 9.0), _T(0.3, 3.0)
    poses = history_from_ns([(3_000_000_000, later), (1_000_000_000, first), (1_000_000_000, second)], "bag /odom")
    assert len(poses) == 2 and poses.span_s == (1.0, 3.0)
    assert np.array_equal(pose_inside(poses, 1.0), first)
    assert np.allclose(pose_inside(poses, 2.0)[:3, 3], [2.0, 0.0, 0.0])
    with pytest.raises(OutsideHistory, match=r"^bag /odom: t=3.000001 s is outside \[1.000000, 3.000000\] s$"):
        pose_inside(poses, 3.000001)
    assert issubclass(OutsideHistory, PoseError)


def test_join_applies_T_base_cam_and_refuses_frames_outside() -> None:
    T_base_cam = np.array([[0, 0, 1, 0.1], [-1, 0, 0, 0], [0, -1, 0, 1.2], [0, 0, 0, 1.0]])  # optical -> REP 103
    poses = PoseSource([(0.0, _T(0.0, 0.0)), (1.0, _T(0.0, 1.0))])
    joined = PoseJoin(_Stamps([0.5, 3.0]), poses, T_base_cam)
    f = joined.read()
    assert np.allclose(f.T_world_base[:3, 3], [0.5, 0, 0])
    # the optical axis (camera z) points along world x, from 0.6 m ahead of the origin at 1.2 m height
    assert np.allclose(f.T_world_cam[:3, 3], [0.6, 0, 1.2])
    assert np.allclose(f.T_world_cam[:3, 2], [1, 0, 0])
    with pytest.raises(PoseError, match="t=3.000000"):
        joined.read()
