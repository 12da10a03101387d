"""`LidarScan`: one revolution of a 2D lidar, and the errors a lidar reader raises instead of returning stale data."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from runtime.errors import Dynam3DError


class LidarError(Dynam3DError):
    """The lidar cannot deliver scans (port gone, health error, unsupported model): the base must not move on it."""


class LidarTimeout(LidarError):
    """No new scan arrived within the timeout."""


class LidarStale(LidarError):
    """The newest scan is older than the maximum age (the lidar stopped spinning or stopped sending)."""


@dataclass(frozen=True)
class LidarScan:
    """One revolution in the lidar's own frame (REP 103: x forward, y left, angles counter-clockwise from x).

    `ranges_m` is 0 where the lidar returned no echo; `stamp_s` is the host's monotonic time the revolution ended.
    """

    stamp_s: float
    angles_rad: np.ndarray  # N float64
    ranges_m: np.ndarray  # N float64, 0 = no return
    quality: np.ndarray  # N uint8 (0..63)

    def __len__(self) -> int:
        return int(self.ranges_m.size)

    @property
    def valid(self) -> np.ndarray:
        return self.ranges_m > 0
