"""`LocalObstacleMap`: the gate's own short-term memory of obstacle points, for what the camera cannot see now.

The model memory's points are one per image patch, too sparse to show a box beside the robot, and they follow the
compat profile's frames. The gate needs denser evidence around the body: the blind zone in front of the bumper and the
sides a turn sweeps. So every decision frame's depth obstacle points (between the floor clearance and the body's
height) are put into the world frame with the frame's pose, thinned to one per `voxel_m` cube, and kept for the last
`keep_frames` frames (an object that moved away leaves its old points only that long) and within `radius_m` of the
robot. The collision monitor's frames during a motion go in too, placed with the odometry read when each arrives
(at 0.8 m/s a frame 30 ms old is placed 2.4 cm off): they show the sides while the robot turns and an object's near
parts while it approaches, before they fall into the blind zone.
"""

from __future__ import annotations

import collections

import numpy as np

from runtime.frames import Frame
from runtime.safety.config import SafetyConfig
from runtime.safety.footprint import Footprint
from runtime.safety.gate import depth_points_base


class LocalObstacleMap:
    """World-frame obstacle points of the last few posed frames."""

    def __init__(self, T_base_cam: np.ndarray, footprint: Footprint, config: SafetyConfig, voxel_m: float = 0.05,
                 keep_frames: int = 60, radius_m: float = 4.0) -> None:
        self.T_base_cam = np.asarray(T_base_cam, dtype=np.float64)
        self.footprint, self.config = footprint, config
        self.voxel_m, self.radius_m = voxel_m, radius_m
        self._frames: collections.deque[np.ndarray] = collections.deque(maxlen=keep_frames)

    def add(self, frame: Frame) -> int:
        """Add `frame`'s obstacle points (it needs `T_world_base`); returns how many voxels it contributed."""
        if frame.T_world_base is None:
            return 0
        pts = depth_points_base(frame, self.T_base_cam, self.config.pixel_stride)
        keep = (pts[:, 2] > self.config.floor_clearance_m) & (pts[:, 2] < self.footprint.height_m)
        keep &= np.hypot(pts[:, 0], pts[:, 1]) <= self.radius_m
        pts = pts[keep]
        T = np.asarray(frame.T_world_base, dtype=np.float64)
        world = pts @ T[:3, :3].T + T[:3, 3]
        if len(world):
            keys = np.floor(world / self.voxel_m).astype(np.int64)
            _, first = np.unique(keys, axis=0, return_index=True)
            world = (keys[first] + 0.5) * self.voxel_m
        self._frames.append(world.astype(np.float32))
        return len(world)

    def points_world(self) -> np.ndarray:
        """All kept points, Nx3 world frame."""
        if not self._frames:
            return np.zeros((0, 3), np.float32)
        return np.concatenate(list(self._frames))
