"""The sim's 2D lidar: pybullet ray casts (`rayTestBatch`) in the scan plane at the lidar's mount, from the base's
true pose, behind `SimRPLidar` (a pty that speaks the RPLidar protocol), so the host's real driver reads it.

Each ray starts where it leaves the robot's body box (the lidar sits inside the body's outline: its own mast and deck
are not obstacles) and ends at the mount's `range_max_m`. Noise and dropouts are the pty firmware's (`SimRPLidar`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from runtime.config.lidar import LidarConfig
from runtime.geometry.transforms import T_from_xy_yaw
from runtime.safety.footprint import Footprint
from sim._pybullet import load_pybullet
from sim.lidar_pty import SimRPLidar

p = load_pybullet()


def _exit_distance_m(origin_xy: np.ndarray, dirs_xy: np.ndarray, body: Footprint | None) -> np.ndarray:
    """Per ray (base frame), how far from `origin_xy` it leaves the body's box (0 when the origin is outside)."""
    if body is None:
        return np.zeros(len(dirs_xy))
    lo = np.array([-body.rear_m, -body.right_m])
    hi = np.array([body.front_m, body.left_m])
    if np.any(origin_xy < lo) or np.any(origin_xy > hi):
        return np.zeros(len(dirs_xy))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(dirs_xy > 0, (hi - origin_xy) / dirs_xy, np.where(dirs_xy < 0, (lo - origin_xy) / dirs_xy, np.inf))
    return t.min(axis=1) + 0.005


class WorldLidar:
    """`ranges(angles_rad)` of a lidar mounted by `mount` on the base at `pose_fn()` (odometry-origin frame placed
    in the world by `origin`, as the camera's `MonitorView`)."""

    def __init__(self, world: Any, pose_fn: Callable[[], tuple[float, float, float]],
                 origin: tuple[float, float, float], mount: LidarConfig, body: Footprint | None = None) -> None:
        self.world, self.pose_fn, self.origin, self.mount, self.body = world, pose_fn, origin, mount, body

    def T_world_base(self) -> np.ndarray:
        x, y, yaw = self.pose_fn()
        ox, oy, oyaw = self.origin
        c, s = math.cos(oyaw), math.sin(oyaw)
        return T_from_xy_yaw(ox + c * x - s * y, oy + s * x + c * y, oyaw + yaw)

    def ranges(self, angles_rad: np.ndarray) -> np.ndarray:
        T_base_lidar = self.mount.T_base_lidar()
        a = np.asarray(angles_rad, dtype=np.float64)
        dirs_lidar = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1)
        dirs_base = dirs_lidar @ T_base_lidar[:3, :3].T
        origin_base = T_base_lidar[:3, 3]
        start_m = _exit_distance_m(origin_base[:2], dirs_base[:, :2], self.body)
        T = self.T_world_base()
        o_world = T[:3, :3] @ origin_base + T[:3, 3]
        d_world = dirs_base @ T[:3, :3].T
        reach = self.mount.range_max_m
        froms = o_world + d_world * start_m[:, None]
        tos = o_world + d_world * reach
        robot = self.world._robot[0] if self.world._robot is not None else None
        with self.world.lock:
            if self.world._cid is None:
                return np.zeros(len(a))
            hits = p.rayTestBatch(froms.tolist(), tos.tolist(), physicsClientId=self.world._cid)
            uid = np.array([h[0] for h in hits])
            fraction = np.array([h[2] for h in hits])
            own = np.nonzero(uid == robot)[0] if robot is not None else np.zeros(0, np.int64)
            if own.size:  # the body box (moved by the contact watch) lags the pose a little: look past it
                start_m[own] = start_m[own] + fraction[own] * (reach - start_m[own]) + 0.01
                again = p.rayTestBatch((o_world + d_world[own] * start_m[own, None]).tolist(), tos[own].tolist(),
                                       physicsClientId=self.world._cid)
                uid[own] = [h[0] for h in again]
                fraction[own] = [h[2] for h in again]
        hit = (uid >= 0) & (uid != (robot if robot is not None else -2))
        return np.where(hit, start_m + fraction * (reach - start_m), 0.0)


def start_sim_lidar(world: Any, pose_fn: Callable[[], tuple[float, float, float]],
                    origin: tuple[float, float, float], mount: LidarConfig, body: Footprint | None = None,
                    seed: int = 0, rate_hz: float = 10.0, points: int = 360) -> SimRPLidar:
    """A running `SimRPLidar` on a pty whose ranges are the world's ray casts; its `port` goes to `RPLidar`."""
    caster = WorldLidar(world, pose_fn, origin, mount, body)
    return SimRPLidar(caster.ranges, rate_hz=rate_hz, points=points, range_max_m=mount.range_max_m,
                      seed=seed).start()
