"""The gate's lidar map: echoes kept in the odometry frame, cleared by a beam that passes through, not by a dropout
or inside a hidden sector, and dropped after `keep_s`."""

from __future__ import annotations

import math

import numpy as np

from runtime.config.lidar import LidarConfig
from runtime.safety.scan_map import ScanObstacleMap, T_from_pose
from runtime.sensors.lidar.scan import LidarScan

MOUNT = LidarConfig(port="/dev/null", xyz_m=(0.0, 0.0, 0.12), hidden_sectors_deg=((160.0, 200.0),))
ANGLES = np.radians(np.arange(360.0)) - math.pi  # counter-clockwise, -180..179 deg


def scan(stamp_s: float, ranges: dict[int, float], default_m: float = 5.0) -> LidarScan:
    """A scan with `default_m` everywhere but the given bearings (whole degrees -> range, 0 = no echo)."""
    r = np.full(ANGLES.size, default_m)
    deg = np.round(np.degrees(ANGLES)).astype(int)
    for d, value in ranges.items():
        r[deg == d] = value
    return LidarScan(stamp_s, ANGLES.copy(), r, np.full(ANGLES.size, 47, np.uint8))


def near_points(m: ScanObstacleMap, T: np.ndarray, within_m: float = 2.0) -> np.ndarray:
    pts = m.points_base(T)
    return pts[np.hypot(pts[:, 0], pts[:, 1]) < within_m]


def test_an_echo_is_kept_in_the_odometry_frame_and_placed_from_a_new_pose() -> None:
    m = ScanObstacleMap(MOUNT)
    m.add(scan(0.0, {90: 1.0, 91: 1.0}), T_from_pose(0.0, 0.0, 0.0))  # 1 m on the left
    pts = near_points(m, T_from_pose(0.0, 0.0, math.pi / 2))  # turned left 90 deg: now straight ahead
    assert len(pts) >= 1 and np.all(np.abs(pts[:, 0] - 1.0) < 0.06) and np.all(np.abs(pts[:, 1]) < 0.06)
    assert np.allclose(pts[:, 2], 0.12)


def test_a_beam_through_a_cell_clears_it_a_dropout_or_the_mast_does_not() -> None:
    m = ScanObstacleMap(MOUNT)
    T = T_from_pose(0.0, 0.0, 0.0)
    m.add(scan(0.0, {0: 1.0, 180: 1.0}), T)  # one echo ahead, one behind (in the mast's sector: not even kept)
    assert len(near_points(m, T)) == 1
    m.add(scan(0.1, {0: 0.0, 180: 5.0}), T)  # no echo ahead this time: dark surfaces drop out; nothing is cleared
    assert len(near_points(m, T)) == 1
    m.add(scan(0.2, {}), T)  # a beam reaches 5 m straight through where the object was: it moved away
    assert len(near_points(m, T)) == 0


def test_a_cell_in_a_hidden_sector_is_kept_until_keep_s() -> None:
    m = ScanObstacleMap(MOUNT, keep_s=1.0)
    m.add(scan(0.0, {90: 1.0}), T_from_pose(0.0, 0.0, 0.0))
    T_turned = T_from_pose(0.0, 0.0, -math.pi / 2)  # turned right 90 deg: the object is now behind, in the mast's shade
    m.add(scan(0.5, {}), T_turned)
    assert len(near_points(m, T_turned)) == 1  # the beams that would pass through it are hidden
    m.add(scan(1.6, {}), T_turned)
    assert len(near_points(m, T_turned)) == 0  # not seen for more than keep_s
