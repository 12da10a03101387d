"""Differential-drive ground truth for the simulated firmwares: true pose, wheel travel, slip, noise, blocking."""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field


@dataclass
class DiffDrive:
    """Integrates commanded body velocities. Wheels turn as commanded over the TRUE `track_m` (odometry sees that; a
    host that assumes another track mis-measures turns); the body moves by the commanded amount times (1 - slip), so
    wheel differencing over-estimates rotation by 1 / (1 - slip_angular); a blocked base neither turns nor moves."""

    track_m: float
    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0
    left_m: float = 0.0  # accumulated wheel travel, what the encoders measure
    right_m: float = 0.0
    linear_mps: float = 0.0  # the wheel-measured body speeds of the last step
    angular_radps: float = 0.0
    slip_linear: float = 0.0
    slip_angular: float = 0.0
    odom_noise_m: float = 0.0  # std of per-step wheel-travel noise
    rate_noise_radps: float = 0.0  # std of the noise on the body rate the base reports (its gyro / 0x221)
    blocked: bool = False
    rng: random.Random = field(default_factory=lambda: random.Random(0))

    def step(self, v_mps: float, w_radps: float, dt_s: float) -> None:
        if self.blocked:
            v_mps = w_radps = 0.0
        self.linear_mps, self.angular_radps = v_mps, w_radps
        dl = (v_mps - 0.5 * w_radps * self.track_m) * dt_s
        dr = (v_mps + 0.5 * w_radps * self.track_m) * dt_s
        if self.odom_noise_m > 0 and (dl or dr):
            dl += self.rng.gauss(0.0, self.odom_noise_m)
            dr += self.rng.gauss(0.0, self.odom_noise_m)
        self.left_m += dl
        self.right_m += dr
        v_true = v_mps * (1.0 - self.slip_linear)
        w_true = w_radps * (1.0 - self.slip_angular)
        mid = self.yaw_rad + 0.5 * w_true * dt_s
        self.x_m += v_true * dt_s * math.cos(mid)
        self.y_m += v_true * dt_s * math.sin(mid)
        self.yaw_rad += w_true * dt_s

    @property
    def body_rate_radps(self) -> float:
        """The rotation rate the body really has (wheel rate less slip), as the base's own rate sensor reports it."""
        w = 0.0 if self.blocked else self.angular_radps * (1.0 - self.slip_angular)
        return w + (self.rng.gauss(0.0, self.rate_noise_radps) if self.rate_noise_radps > 0 else 0.0)

    def pose(self) -> tuple[float, float, float]:
        """(x_m, y_m, yaw_rad) with yaw unwrapped (accumulated), so tests can compare turns beyond +-pi."""
        return self.x_m, self.y_m, self.yaw_rad
