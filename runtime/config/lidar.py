"""`LidarConfig`: the robot file's `[lidar]`, a 2D lidar's port, model and mount. No `[lidar]` (or `port = ""`): the
robot has none and the safety layers use the camera alone.

```toml
[lidar]
port = "/dev/ttyUSB0"
model = "a1"                      # a1 | a2 (RPLidar; the motor follows DTR)
xyz_m = [0.0, 0.0, 0.20]          # T_base_lidar: the scan plane's height is xyz_m[2]
rpy_rad = [0.0, 0.0, 0.0]         # yaw turns the lidar's 0 degrees; the scan plane must stay level
range_min_m = 0.15                # echoes nearer than this are the lidar's own housing or noise
range_max_m = 8.0
hidden_sectors_deg = [[150, 210]] # bearings (lidar frame, counter-clockwise from its x) the mast hides
max_age_s = 0.5                   # a scan older than this stops the base, like a silent camera
```
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from runtime.errors import ConfigError

MODELS = ("a1", "a2")


def _number(name: str, value: object, lo: float, hi: float, unit: str = "") -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not lo <= value <= hi:
        raise ConfigError(f"[lidar] {name} must be a number in [{lo}, {hi}]{unit}, got {value!r}")


@dataclass(frozen=True)
class LidarConfig:
    """A 2D lidar mounted on the base; `enabled` when `port` is set."""

    port: str = ""  # serial device; empty: no lidar
    model: str = "a1"
    baudrate: int = 0  # 0: the model's (115200 for A1/A2)
    xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.2)
    rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    range_min_m: float = 0.15
    range_max_m: float = 8.0
    hidden_sectors_deg: tuple[tuple[float, float], ...] = ()
    max_age_s: float = 0.5  # A1 at its default 5.5 Hz: a scan ends every 0.18 s; this allows two late ones
    timeout_s: float = 2.0  # start-up: answers to requests, and the first scan

    def __post_init__(self) -> None:
        if not isinstance(self.port, str):
            raise ConfigError(f"[lidar] port must be a string (a serial device such as /dev/ttyUSB0), got "
                              f"{self.port!r}")
        if self.model not in MODELS:
            raise ConfigError(f"[lidar] model must be one of {list(MODELS)} (RPLidar), got {self.model!r}")
        if isinstance(self.baudrate, bool) or not isinstance(self.baudrate, int) or self.baudrate < 0:
            raise ConfigError(f"[lidar] baudrate must be a whole number >= 0 (0: the model's), got {self.baudrate!r}")
        for key in ("xyz_m", "rpy_rad"):
            value = tuple(getattr(self, key))
            if len(value) != 3 or not all(isinstance(v, int | float) and math.isfinite(v) for v in value):
                raise ConfigError(f"[lidar] {key} must be 3 finite numbers, got {getattr(self, key)!r}")
            object.__setattr__(self, key, tuple(float(v) for v in value))
        roll, pitch, _ = self.rpy_rad
        if max(abs(roll), abs(pitch)) > math.radians(5):
            raise ConfigError(f"[lidar] rpy_rad roll and pitch must be within 5 degrees of level (got "
                              f"{math.degrees(roll):.1f}, {math.degrees(pitch):.1f}): the safety layers take the scan "
                              "as a horizontal plane at xyz_m[2]; level the lidar")
        _number("xyz_m[2]", self.xyz_m[2], 0.02, 3.0, " m (the scan plane's height above the floor)")
        _number("range_min_m", self.range_min_m, 0.0, 5.0, " m")
        _number("range_max_m", self.range_max_m, 0.5, 40.0, " m")
        if self.range_max_m <= self.range_min_m:
            raise ConfigError(f"[lidar] range_max_m ({self.range_max_m}) must be > range_min_m ({self.range_min_m})")
        _number("max_age_s", self.max_age_s, 0.05, 2.0, " s")
        _number("timeout_s", self.timeout_s, 0.1, 30.0, " s")
        sectors = []
        for i, sector in enumerate(self.hidden_sectors_deg):
            if (not isinstance(sector, list | tuple) or len(sector) != 2
                    or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in sector)):
                raise ConfigError(f"[lidar] hidden_sectors_deg[{i}] must be [from, to] in degrees, got {sector!r}")
            lo, hi = float(sector[0]), float(sector[1])
            if not (-360.0 <= lo <= 360.0 and -360.0 <= hi <= 360.0) or (hi - lo) % 360.0 > 270.0:
                raise ConfigError(f"[lidar] hidden_sectors_deg[{i}] = {list(sector)}: each bound must lie in "
                                  "[-360, 360] and a sector may hide at most 270 degrees (from -> to, "
                                  "counter-clockwise)")
            sectors.append((lo, hi))
        object.__setattr__(self, "hidden_sectors_deg", tuple(sectors))

    @property
    def enabled(self) -> bool:
        return bool(self.port)

    @property
    def height_m(self) -> float:
        return self.xyz_m[2]

    def T_base_lidar(self) -> np.ndarray:
        """Base <- lidar (both REP 103: x forward, y left, z up)."""
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("xyz", self.rpy_rad).as_matrix()
        T[:3, 3] = self.xyz_m
        return T

    def hidden(self, angles_rad: np.ndarray) -> np.ndarray:
        """Mask of lidar-frame bearings inside a hidden sector."""
        deg = np.degrees(np.asarray(angles_rad, dtype=np.float64)) % 360.0
        out = np.zeros(deg.shape, bool)
        for lo, hi in self.hidden_sectors_deg:
            out |= (deg - lo % 360.0) % 360.0 <= (hi - lo) % 360.0
        return out
