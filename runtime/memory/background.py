"""Floor / wall / ceiling test per segment (issue 18): is a 2D segment scene structure rather than an object?

Gravity is the world's -z (the frames' `T_world_cam` are z-up, reference §2.1); the memory frame differs from the
world only by a z shift (`dz`, the camera height the profile drops), so heights are compared in the world. A point is

* floor when its world height is within `floor_band_m` of the floor (`MemoryConfig.floor_z_m`),
* ceiling when it is more than `ceiling_above_cam_m` above the camera,
* wall when it lies on a vertical plane (normal perpendicular to gravity, found by a 2-point RANSAC on the ground
  projection, `plane_tol_m`) whose inliers span at least `wall_height_m` vertically or `wall_width_m` horizontally
  (taller or wider than furniture: a 1.8 m shelf against a wall is not a wall), or that holds at least
  `wall_points` cells (half a 24x24 frame: a wall seen from close up, narrower than `wall_width_m` in view).

A segment is background when such points make up at least `min_share` of it. Fixed seed: the result is
deterministic. The compat profile decides what happens to background segments (`CompatProfile.background`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BackgroundTest:
    """Thresholds of the structure test (metres); defaults fit indoor rooms with a 2.5-3 m ceiling."""

    floor_band_m: float = 0.08
    ceiling_above_cam_m: float = 0.9
    plane_tol_m: float = 0.04
    wall_height_m: float = 1.9
    wall_width_m: float = 1.5
    wall_points: int = 288  # or a vertical plane holding half a 24x24 frame: a wall seen from close up
    min_share: float = 0.6
    ransac_iters: int = 48
    max_walls: int = 2


def _wall_inliers(p: np.ndarray, test: BackgroundTest, rng: np.random.Generator) -> np.ndarray:
    """Mask of the points on the best vertical plane that is wall-sized (all False if none)."""
    n = p.shape[0]
    if n < 6:
        return np.zeros(n, bool)
    xy = p[:, :2].astype(np.float64)
    best = np.zeros(n, bool)
    for _ in range(test.ransac_iters):
        i, j = rng.choice(n, 2, replace=False)
        d = xy[j] - xy[i]
        length = float(np.hypot(*d))
        if length < 1e-3:
            continue
        normal = np.array([-d[1], d[0]]) / length
        inl = np.abs((xy - xy[i]) @ normal) < test.plane_tol_m
        if inl.sum() > best.sum():
            best = inl
    if best.sum() < 6:
        return np.zeros(n, bool)
    q = p[best]
    height = float(q[:, 2].max() - q[:, 2].min())
    width = float(np.linalg.norm(q[:, :2].max(axis=0) - q[:, :2].min(axis=0)))
    if height >= test.wall_height_m or width >= test.wall_width_m or int(best.sum()) >= test.wall_points:
        return best
    return np.zeros(n, bool)


def structure_mask(points_world: np.ndarray, cam_z_world: float, floor_z_m: float,
                   test: BackgroundTest = BackgroundTest()) -> np.ndarray:
    """Per point: True where it is floor, ceiling or wall (see the module docstring)."""
    p = np.asarray(points_world, np.float64)
    out = (p[:, 2] < floor_z_m + test.floor_band_m) | (p[:, 2] > cam_z_world + test.ceiling_above_cam_m)
    rng = np.random.default_rng(0)
    rest = np.flatnonzero(~out)
    for _ in range(test.max_walls):
        if rest.size < 6:
            break
        wall = _wall_inliers(p[rest], test, rng)
        if not wall.any():
            break
        out[rest[wall]] = True
        rest = rest[~wall]
    return out


def background_segments(point_sets: list[np.ndarray], dz: float, cam_z_world: float, floor_z_m: float,
                        test: BackgroundTest = BackgroundTest()) -> np.ndarray:
    """[G] bool: which segments (memory-frame point sets, world z = z + `dz`) are floor/wall/ceiling."""
    out = np.zeros(len(point_sets), bool)
    for g, pts in enumerate(point_sets):
        if len(pts) == 0:
            continue
        pw = np.asarray(pts, np.float64).copy()
        pw[:, 2] += dz
        out[g] = structure_mask(pw, cam_z_world, floor_z_m, test).mean() >= test.min_share
    return out
