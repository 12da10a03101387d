"""`ScanObstacleMap`: the gate's memory of 2D lidar echoes, in the odometry frame, for what the lidar cannot see now.

A scan shows the whole circle except the sectors the mast hides; while the robot turns, those sectors sweep over
what the lidar saw a moment ago. So every scan's echoes are kept as cells of `cell_m` in the odometry frame (the
frame `base.pose()` reports, so no camera or world pose is needed), each with the time it was last seen. A kept cell
that a new scan sees through (every beam through it, outside the hidden sectors, has an echo farther than the cell by
more than `clear_margin_m`) is cleared at once: something moved away. A beam with no echo clears nothing (dark or shiny
surfaces drop out of a scan now and then). A cell not seen for `keep_s` is dropped, and one farther than `radius_m`
from the robot.

Its own map, not the camera's `LocalObstacleMap`: the lidar is stamped on the host's monotonic clock, the camera's
frames on theirs, and each source clears what it can see through.
"""

from __future__ import annotations

import math

import numpy as np

from runtime.config.lidar import LidarConfig
from runtime.sensors.lidar.points import scan_points_base
from runtime.sensors.lidar.scan import LidarScan


def T_from_pose(x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
    T = np.eye(4)
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = x_m, y_m
    return T


class ScanObstacleMap:
    """Odometry-frame obstacle cells from a 2D lidar, seen in the last `keep_s` seconds within `radius_m`."""

    def __init__(self, mount: LidarConfig, cell_m: float = 0.05, keep_s: float = 10.0, radius_m: float = 4.0,
                 clear_margin_m: float = 0.1) -> None:
        self.mount = mount
        self.cell_m, self.keep_s, self.radius_m, self.clear_margin_m = cell_m, keep_s, radius_m, clear_margin_m
        self._cells = np.zeros((0, 2), np.int64)
        self._seen_s = np.zeros(0, np.float64)
        self.last_stamp_s = -math.inf

    def __len__(self) -> int:
        return int(self._seen_s.size)

    def add(self, scan: LidarScan, T_odom_base: np.ndarray) -> int:
        """Add `scan` taken at odometry pose `T_odom_base`; returns how many cells it showed. A scan already added
        (same stamp) is skipped."""
        if scan.stamp_s <= self.last_stamp_s:
            return 0
        self.last_stamp_s = scan.stamp_s
        T = np.asarray(T_odom_base, dtype=np.float64)
        if self._seen_s.size:
            keep = ~self._seen_through(scan, T)
            self._cells, self._seen_s = self._cells[keep], self._seen_s[keep]
        pts = scan_points_base(scan, self.mount)
        odom = pts @ T[:3, :3].T + T[:3, 3]
        new = np.unique(np.floor(odom[:, :2] / self.cell_m).astype(np.int64), axis=0)
        cells = np.concatenate([self._cells, new])
        seen = np.concatenate([self._seen_s, np.full(len(new), scan.stamp_s)])
        order = np.lexsort((-seen, cells[:, 1], cells[:, 0]))
        cells, seen = cells[order], seen[order]
        first = np.ones(len(cells), bool)
        first[1:] = np.any(cells[1:] != cells[:-1], axis=1)
        cells, seen = cells[first], seen[first]
        centres = (cells + 0.5) * self.cell_m
        live = (seen >= scan.stamp_s - self.keep_s) & (np.hypot(*(centres - T[:2, 3]).T) <= self.radius_m)
        self._cells, self._seen_s = cells[live], seen[live]
        return int(len(new))

    def _seen_through(self, scan: LidarScan, T_odom_base: np.ndarray) -> np.ndarray:
        """Kept cells the scan shows free: an echo beyond them on their bearing."""
        T_lidar_odom = np.linalg.inv(T_odom_base @ self.mount.T_base_lidar())
        c = (self._cells + 0.5) * self.cell_m
        p = np.column_stack([c, np.zeros(len(c))]) @ T_lidar_odom[:3, :3].T + T_lidar_odom[:3, 3]
        rng = np.hypot(p[:, 0], p[:, 1])
        bearing = np.arctan2(p[:, 1], p[:, 0])
        order = np.argsort(scan.angles_rad)
        angles, ranges = scan.angles_rad[order], scan.ranges_m[order]
        if angles.size < 2:
            return np.zeros(len(c), bool)
        # every beam through the cell (within half its diagonal of its centre's bearing) must return an echo beyond
        # it: a thin leg off the centre's bearing keeps its cell, and a beam with no echo counts as no evidence
        half = np.arctan2(math.sqrt(0.5) * self.cell_m, np.maximum(rng, 1e-3))
        lo = np.searchsorted(angles, bearing - half)
        hi = np.searchsorted(angles, bearing + half, side="right")
        echo = np.where(ranges > 0, ranges, 0.0)
        nearest = np.full(len(c), np.inf)
        for k in range(int((hi - lo).max(initial=0))):
            idx = lo + k
            inside = idx < hi
            nearest = np.where(inside, np.minimum(nearest, echo[np.minimum(idx, angles.size - 1)]), nearest)
        crossed = (hi > lo) & (bearing - half >= angles[0]) & (bearing + half <= angles[-1])
        in_range = (rng > self.mount.range_min_m) & (rng < self.mount.range_max_m - self.clear_margin_m)
        free = crossed & (nearest > rng + self.clear_margin_m)
        return free & in_range & ~self.mount.hidden(bearing)

    def points_base(self, T_odom_base: np.ndarray) -> np.ndarray:
        """Kept cell centres, Nx3 in the base frame at odometry pose `T_odom_base` (at the scan plane's height)."""
        c = (self._cells + 0.5) * self.cell_m
        odom = np.column_stack([c, np.full(len(c), self.mount.height_m)])
        T_base_odom = np.linalg.inv(np.asarray(T_odom_base, dtype=np.float64))
        out = odom @ T_base_odom[:3, :3].T + T_base_odom[:3, 3]
        out[:, 2] = self.mount.height_m
        return out
