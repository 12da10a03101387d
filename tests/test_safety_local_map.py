"""The gate's local obstacle map: what it keeps, for how long, and what clears it (depth frames built by hand)."""

from __future__ import annotations

import numpy as np

from runtime.frames import Frame
from runtime.safety.config import SafetyConfig
from runtime.safety.footprint import Footprint
from runtime.safety.local_map import LocalObstacleMap

# camera 1.0 m above the base origin, looking forward: optical z = base x, optical x = -base y, optical y = -base z
T_BASE_CAM = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 1.0], [0, 0, 0, 1]], dtype=float)
K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
BODY = Footprint(length_m=0.612, width_m=0.58, height_m=1.35)
H, W = 240, 320


def _frame(depth: np.ndarray, stamp_s: float, T_world_base: np.ndarray | None = None) -> Frame:
    pose = np.eye(4) if T_world_base is None else T_world_base
    return Frame(np.zeros((H, W, 3), np.uint8), depth.astype(np.float32), K, stamp_s, 0.001, T_world_base=pose)


def _box_ahead(distance_m: float, cols: slice = slice(140, 180), rows: slice = slice(130, 200)) -> np.ndarray:
    """A depth image with a box face `distance_m` ahead (below the camera, so between floor and body height)."""
    d = np.zeros((H, W), np.float32)
    d[rows, cols] = distance_m
    return d


def _map() -> LocalObstacleMap:
    return LocalObstacleMap(T_BASE_CAM, BODY, SafetyConfig(), keep_s=30.0)


def _near(points: np.ndarray, x: float, tol: float = 0.1) -> int:
    return int((np.abs(points[:, 0] - x) < tol).sum())


def test_an_object_seen_on_the_way_in_is_kept_through_seconds_of_frames_at_camera_rate() -> None:
    """The regression: a map kept by frame count forgot a box after ~2 s of 30 fps monitor frames looking away."""
    m = _map()
    m.add(_frame(_box_ahead(1.5), 0.0))
    assert _near(m.points_world(), 1.5) > 0
    turned = np.eye(4)
    turned[:2, :2] = [[0.0, 1.0], [-1.0, 0.0]]  # facing -90 deg: the box is now beside the robot, out of view
    for k in range(1, 300):  # 10 s at 30 fps of empty views
        m.add(_frame(np.zeros((H, W)), k / 30.0, turned))
    assert _near(m.points_world(), 1.5) > 0


def test_voxels_unseen_for_keep_s_are_dropped() -> None:
    m = _map()
    m.add(_frame(_box_ahead(1.5), 0.0))
    turned = np.eye(4)
    turned[:2, :2] = [[0.0, 1.0], [-1.0, 0.0]]
    m.add(_frame(np.zeros((H, W)), 31.0, turned))
    assert len(m) == 0


def test_a_box_that_moved_away_is_cleared_when_the_camera_sees_through_it() -> None:
    m = _map()
    m.add(_frame(_box_ahead(1.2), 0.0))
    assert _near(m.points_world(), 1.2) > 0
    wall = np.full((H, W), 3.0, np.float32)  # the same view, box gone: free space up to a wall at 3 m
    m.add(_frame(wall, 0.1))
    pts = m.points_world()
    assert _near(pts, 1.2) == 0 and _near(pts, 3.0) > 0


def test_a_thin_post_is_not_cleared_by_the_wall_pixels_beside_it() -> None:
    m = _map()
    post = _box_ahead(1.0, cols=slice(158, 161))  # 3 px: 1 cm at 1 m
    m.add(_frame(post, 0.0))
    n_post = _near(m.points_world(), 1.0)
    assert n_post > 0
    again = np.full((H, W), 3.0, np.float32)
    again[130:200, 158:161] = 1.0  # seen again, with the wall behind it
    m.add(_frame(again, 0.1))
    assert _near(m.points_world(), 1.0) == n_post


def test_a_frame_without_a_pose_or_stamp_adds_nothing() -> None:
    m = _map()
    assert m.add(Frame(np.zeros((H, W, 3), np.uint8), _box_ahead(1.0), K, 0.0, 0.001)) == 0
    assert m.add(_frame(_box_ahead(1.0), float("nan"))) == 0
    assert len(m) == 0
