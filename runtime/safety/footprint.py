"""`Footprint`: the robot's body as a box in the base frame, what every safety check measures from.

The base origin (where odometry and `T_base_cam` are anchored) need not be the body's centre: `origin_x_m`/`origin_y_m`
say where the origin lies relative to the centre (x forward, y left). Distances the gate and the collision monitor
report are from the bumper (the body's front face), not from the origin: on a 0.612 m Scout Mini the two differ by
0.306 m, more than a typical stop distance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from runtime.errors import ConfigError


@dataclass(frozen=True)
class Footprint:
    """`[body]` of the robot file: the box that must not touch anything (metres)."""

    length_m: float = 0.612
    width_m: float = 0.580
    height_m: float = 1.35
    origin_x_m: float = 0.0  # base origin minus body centre, along x (forward)
    origin_y_m: float = 0.0  # ... along y (left)

    def __post_init__(self) -> None:
        for name, lo, hi in (("length_m", 0.05, 5.0), ("width_m", 0.05, 5.0), ("height_m", 0.05, 5.0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not lo <= value <= hi:
                raise ConfigError(f"[body] {name} must be a number in [{lo}, {hi}] m, got {value!r}")
        for name, half in (("origin_x_m", self.length_m / 2), ("origin_y_m", self.width_m / 2)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not abs(value) <= half:
                raise ConfigError(f"[body] {name} must lie inside the body (|{name}| <= {half:.3f} m), got {value!r}")

    # --- extents from the base origin (all >= 0) -------------------------------------------------------------------
    @property
    def front_m(self) -> float:
        """Origin to the bumper (front face)."""
        return self.length_m / 2 - self.origin_x_m

    @property
    def rear_m(self) -> float:
        return self.length_m / 2 + self.origin_x_m

    @property
    def left_m(self) -> float:
        return self.width_m / 2 - self.origin_y_m

    @property
    def right_m(self) -> float:
        return self.width_m / 2 + self.origin_y_m

    @property
    def centre_base(self) -> tuple[float, float]:
        """The body centre in the base frame."""
        return -self.origin_x_m, -self.origin_y_m

    @property
    def swept_radius_m(self) -> float:
        """Radius of the circle a turn in place sweeps: the origin's distance to the farthest corner."""
        return math.hypot(max(self.front_m, self.rear_m), max(self.left_m, self.right_m))

    def inside(self, points_xy: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
        """Mask of base-frame (x, y) points inside the footprint grown by `margin_m` on every side."""
        x, y = points_xy[:, 0], points_xy[:, 1]
        return ((x <= self.front_m + margin_m) & (x >= -self.rear_m - margin_m)
                & (y <= self.left_m + margin_m) & (y >= -self.right_m - margin_m))
