"""Obstacle gate: before `forward(d)`, look for obstacles in the robot's corridor and shorten or refuse the motion.

The corridor is the box the robot sweeps: |y| <= width/2 + margin, 0 < x <= d + stop distance, between the floor
clearance and the robot's height, in the base frame (x forward, z up). Evidence comes from the current depth image
(deprojected with the frame's own K and `T_base_cam`) and, optionally, from remembered world points, which cover the
blind zone in front of the bumper that a D435 (min range ~0.3 m, 58 degree HFOV at 1.25 m) cannot see.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from runtime.errors import ConfigError
from runtime.frames import Frame

ROUNDING_SLACK_M = 0.005


@dataclass(frozen=True)
class GateConfig:
    """Geometry of the corridor check; metres."""

    robot_width_m: float = 0.5
    side_margin_m: float = 0.05
    stop_distance_m: float = 0.2  # keep this far from the nearest obstacle
    floor_clearance_m: float = 0.05  # points lower than this are floor
    robot_height_m: float = 1.4  # points higher than this pass over the robot
    min_points: int = 20  # fewer hits than this in a slice is treated as noise
    pixel_stride: int = 2  # deproject every n-th pixel (640x480 -> 76,800 points)

    def __post_init__(self) -> None:
        for name in ("robot_width_m", "stop_distance_m", "robot_height_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"safety gate: {name} must be > 0, got {getattr(self, name)}")
        if self.floor_clearance_m >= self.robot_height_m:
            raise ConfigError("safety gate: floor_clearance_m must be below robot_height_m")
        if self.pixel_stride < 1 or self.min_points < 1:
            raise ConfigError("safety gate: pixel_stride and min_points must be >= 1")


@dataclass(frozen=True)
class GateDecision:
    """What the gate allows: `allowed_m` <= `requested_m`; `reason` says why it was shortened ("" when not)."""

    requested_m: float
    allowed_m: float
    nearest_obstacle_m: float | None
    reason: str

    @property
    def shortened(self) -> bool:
        return self.allowed_m < self.requested_m


class ObstacleGate:
    """Checks forward motions against depth and memory points; turns in place are not gated (the base is round)."""

    def __init__(self, T_base_cam: np.ndarray, config: GateConfig | None = None, step_m: float = 0.0) -> None:
        self.T_base_cam = np.asarray(T_base_cam, dtype=np.float64)
        if self.T_base_cam.shape != (4, 4):
            raise ConfigError(f"safety gate: T_base_cam must be 4x4, got {self.T_base_cam.shape}")
        self.config = config or GateConfig()
        self.step_m = step_m  # when > 0, allowed distances are rounded down to whole steps

    def depth_points_base(self, frame: Frame) -> np.ndarray:
        """Valid depth pixels of `frame` as Nx3 points in the base frame."""
        s = self.config.pixel_stride
        depth = frame.depth_m[::s, ::s]
        v, u = np.nonzero(depth > 0)
        z = depth[v, u].astype(np.float64)
        u = u * s
        v = v * s
        fx, fy, cx, cy = frame.K[0, 0], frame.K[1, 1], frame.K[0, 2], frame.K[1, 2]
        p_cam = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=1)
        return p_cam @ self.T_base_cam[:3, :3].T + self.T_base_cam[:3, 3]

    def nearest_obstacle_m(self, points_base: np.ndarray, reach_m: float) -> float | None:
        """Forward distance of the nearest obstacle inside the corridor up to `reach_m`, or None if clear."""
        c = self.config
        half = c.robot_width_m / 2 + c.side_margin_m
        x, y, z = points_base[:, 0], points_base[:, 1], points_base[:, 2]
        inside = (x > 0) & (x <= reach_m) & (np.abs(y) <= half) & (z > c.floor_clearance_m) & (z < c.robot_height_m)
        xs = np.sort(x[inside])
        if xs.size < c.min_points:
            return None
        return float(xs[c.min_points - 1])  # robust nearest: the min_points-th closest hit

    def check_forward(
        self,
        distance_m: float,
        frame: Frame,
        memory_points_world: np.ndarray | None = None,
        T_world_base: np.ndarray | None = None,
    ) -> GateDecision:
        """Decide how far the robot may drive forward now."""
        if distance_m <= 0:
            return GateDecision(distance_m, distance_m, None, "")
        reach = distance_m + self.config.stop_distance_m
        clouds = [self.depth_points_base(frame)]
        if memory_points_world is not None and len(memory_points_world) and T_world_base is not None:
            T_base_world = np.linalg.inv(T_world_base)
            pts = np.asarray(memory_points_world, dtype=np.float64)
            clouds.append(pts @ T_base_world[:3, :3].T + T_base_world[:3, 3])
        nearest = self.nearest_obstacle_m(np.concatenate(clouds), reach)
        if nearest is None:
            return GateDecision(distance_m, distance_m, None, "")
        allowed = max(0.0, nearest - self.config.stop_distance_m)
        if self.step_m > 0:  # whole steps; 5 mm of slack (the bridge's distance tolerance) absorbs depth quantisation
            allowed = np.floor((allowed + ROUNDING_SLACK_M) / self.step_m) * self.step_m
        allowed = float(min(allowed, distance_m))
        if allowed >= distance_m:
            return GateDecision(distance_m, distance_m, nearest, "")
        why = (
            f"obstacle {nearest:.2f} m ahead in the {self.config.robot_width_m:.2f} m corridor: "
            + (f"forward shortened {distance_m:.2f} -> {allowed:.2f} m" if allowed > 0 else "forward refused")
        )
        return GateDecision(distance_m, allowed, nearest, why)
