"""A scan as obstacle points in the base frame, and `LidarFeed`: the driver and its mount, as the safety layers read
them (the newest scan's points, or `LidarStale` / `LidarError`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from runtime.config.lidar import LidarConfig
from runtime.sensors.lidar.scan import LidarScan


def scan_points_base(scan: LidarScan, mount: LidarConfig) -> np.ndarray:
    """The scan's echoes within the range limits and outside the hidden sectors, as Nx3 base-frame points."""
    r = scan.ranges_m
    keep = (r >= max(mount.range_min_m, 1e-3)) & (r <= mount.range_max_m) & ~mount.hidden(scan.angles_rad)
    a, r = scan.angles_rad[keep], r[keep]
    local = np.stack([r * np.cos(a), r * np.sin(a), np.zeros_like(r)], axis=1)
    T = mount.T_base_lidar()
    return local @ T[:3, :3].T + T[:3, 3]


@dataclass
class LidarPoints:
    """One scan's obstacle points (base frame at the scan's end), its end time (monotonic) and the scan itself."""

    stamp_s: float
    points_base: np.ndarray  # Nx3
    scan: LidarScan


class LidarFeed:
    """`reader` (an `RPLidar`, or anything with `read_latest(max_age_s)` and `read(timeout_s)`) with its mount."""

    def __init__(self, reader: Any, mount: LidarConfig) -> None:
        self.reader, self.mount = reader, mount

    def latest(self, max_age_s: float | None = None) -> LidarPoints:
        """The newest scan's points; raises `LidarStale` when it is older than `max_age_s` (default: the mount's)."""
        scan = self.reader.read_latest(self.mount.max_age_s if max_age_s is None else max_age_s)
        return LidarPoints(scan.stamp_s, scan_points_base(scan, self.mount), scan)
