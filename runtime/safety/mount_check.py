"""Camera mount check: how far ahead of the bumper the camera first sees the floor, from `T_base_cam`, K and the body.

Everything nearer than that (the blind zone) is known only from the memory's points, which the robot saw from
farther away, and from the collision monitor's last frames before it drove on. A level D435i 1.25 m up sees the floor
only about 3 m ahead of the bumper; a low box or a cable there is never in any frame. The check runs before the base
is enabled and refuses a blind zone beyond `[safety] max_blind_zone_m` unless the robot file says
`accept_blind_zone = true`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from runtime.errors import ConfigError
from runtime.safety.config import SafetyConfig
from runtime.safety.footprint import Footprint

START_CLEAR_M = 1.0  # the operator keeps this much clear around the body at start: no frame has shown it yet


@dataclass(frozen=True)
class MountReport:
    """`blind_zone_m`: bumper to the nearest floor point in view, within the body's width (inf: floor never seen)."""

    blind_zone_m: float
    accepted: bool

    def as_dict(self) -> dict:
        return {"blind_zone_m": None if math.isinf(self.blind_zone_m) else round(self.blind_zone_m, 3),
                "accepted": self.accepted}


def blind_zone_m(T_base_cam: np.ndarray, K: np.ndarray, width: int, height: int, footprint: Footprint) -> float:
    """Bumper-to-floor distance of the nearest floor point any pixel sees ahead of the bumper, in the body's width."""
    u, v = np.meshgrid(np.arange(0, width, 2, dtype=np.float64), np.arange(0, height, 2, dtype=np.float64))
    rays = np.stack([(u.ravel() - K[0, 2]) / K[0, 0], (v.ravel() - K[1, 2]) / K[1, 1], np.ones(u.size)], axis=1)
    R, t = T_base_cam[:3, :3], T_base_cam[:3, 3]
    d = rays @ R.T  # ray directions in the base frame
    down = d[:, 2] < -1e-9
    if t[2] <= 0 or not down.any():
        return math.inf
    s = -t[2] / d[down, 2]
    x = t[0] + s * d[down, 0]
    y = t[1] + s * d[down, 1]
    ahead = (x > footprint.front_m) & (y <= footprint.left_m) & (y >= -footprint.right_m)
    if not ahead.any():
        return math.inf
    return float(x[ahead].min() - footprint.front_m)


def check_mount(T_base_cam: np.ndarray, K: np.ndarray, width: int, height: int, footprint: Footprint,
                config: SafetyConfig, where: str = "robot config") -> MountReport:
    """The blind zone; `ConfigError` naming `where` and the keys when it exceeds the limit and is not accepted."""
    blind = blind_zone_m(np.asarray(T_base_cam, dtype=np.float64), np.asarray(K, dtype=np.float64), width, height,
                         footprint)
    if blind <= config.max_blind_zone_m:
        return MountReport(blind, True)
    if config.accept_blind_zone:
        return MountReport(blind, True)
    seen = ("never sees the floor ahead" if math.isinf(blind)
            else f"sees the floor only {blind:.2f} m ahead of the bumper")
    raise ConfigError(
        f"{where}: [extrinsic] rpy_rad: the camera {seen} (limit [safety] max_blind_zone_m = "
        f"{config.max_blind_zone_m} m), so low obstacles nearer than that are never in view; pitch the camera down "
        "(e.g. rpy_rad = [0.0, 0.25, 0.0]) or, to accept the blind zone, set [safety] accept_blind_zone = true"
    )
