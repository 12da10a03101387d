"""Floor / wall / ceiling test per segment (issue 18): is a 2D segment scene structure rather than an object?

Gravity is the world's -z (the frames' `T_world_cam` are z-up, reference §2.1); the memory frame differs from the
world only by a z shift (`dz`, the camera height the profile drops), so heights are compared in the world. A point is

* floor when its world height is within `floor_band_m` of the floor (`MemoryConfig.floor_z_m`),
* ceiling when it is more than `ceiling_above_cam_m` above the camera,
* wall when it lies on a vertical plane (normal perpendicular to gravity, found by a 2-point RANSAC on the ground
  projection, `plane_tol_m`) whose inliers span at least `wall_height_m` vertically or `wall_width_m` horizontally
  (taller or wider than furniture: a 1.8 m shelf against a wall is not a wall), or that holds at least
  `wall_points` cells (half a 24x24 frame: a wall seen from close up, narrower than `wall_width_m` in view).

A segment is background when such points make up at least `min_share` of it. Up to `max_walls` planes are taken
per segment, each from the points the earlier ones left. Fixed seed: every segment draws its hypotheses from the
same stream (`ransac_pairs.py`), so the result is deterministic. All segments of a frame and all hypotheses are tested
in one array pass per wall round (the work is hypotheses x the frame's points, about 28k residuals). The compat
profile decides what happens to background segments (`CompatProfile.background`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from runtime.memory.ransac_pairs import hypothesis_pairs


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


def _starts(lengths: np.ndarray) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)


def _wall_round(p: np.ndarray, seg: np.ndarray, sizes: np.ndarray, offsets: np.ndarray, test: BackgroundTest
                ) -> tuple[np.ndarray, np.ndarray]:
    """One RANSAC round over sets laid end to end (`seg` [N] set id, nondecreasing; `sizes` [S] >= 6 each):
    per point, whether it is on its set's best vertical plane and that plane is wall-sized; and the stream positions
    after the round."""
    iters = test.ransac_iters
    starts = _starts(sizes)
    pairs, after = hypothesis_pairs(sizes, offsets, iters)  # [S, H, 2] local indices
    glob = pairs + starts[:, None, None]
    x, y = p[:, 0], p[:, 1]
    dx = x[glob[..., 1]] - x[glob[..., 0]]
    dy = y[glob[..., 1]] - y[glob[..., 0]]
    length = np.hypot(dx, dy)
    usable = length >= 1e-3
    with np.errstate(invalid="ignore", divide="ignore"):
        nx, ny = -dy / length, dx / length
    ref = glob[..., 0]
    # residual of every point to every hypothesis of its own set: [N, H], each point's row gathered from its set's
    # [S, H] rows (whole-row takes: gathering columns of a transposed array cost ten times more)
    # |(x - px) nx + (y - py) ny|, the same operations in the same order, each written over its operand (no
    # [N, H] float64 temporary per step)
    res = np.take(x[ref], seg, axis=0)
    np.subtract(x[:, None], res, out=res)
    res *= np.take(nx, seg, axis=0)
    along_y = np.take(y[ref], seg, axis=0)
    np.subtract(y[:, None], along_y, out=along_y)
    along_y *= np.take(ny, seg, axis=0)
    res += along_y
    inl = np.abs(res, out=res) < test.plane_tol_m
    counts = np.add.reduceat(inl, starts, axis=0).astype(np.int64)  # [S, H]
    counts[~usable] = -1
    best = counts.argmax(axis=1)  # the first of the largest, as a strict "more inliers" scan keeps
    best_n = counts[np.arange(sizes.size), best]
    on = inl[np.arange(seg.size), best[seg]]
    q = np.where(on[:, None], p, np.nan)
    with np.errstate(invalid="ignore"):
        hi = np.fmax.reduceat(q, starts, axis=0)
        lo = np.fmin.reduceat(q, starts, axis=0)
    height = hi[:, 2] - lo[:, 2]
    width = np.sqrt((hi[:, 0] - lo[:, 0]) ** 2 + (hi[:, 1] - lo[:, 1]) ** 2)
    big = (height >= test.wall_height_m) | (width >= test.wall_width_m) | (best_n >= test.wall_points)
    wall = (best_n >= 6) & big
    return on & wall[seg], after


def structure_flags(points_world: np.ndarray, lengths: np.ndarray, cam_z_world: float, floor_z_m: float,
                    test: BackgroundTest = BackgroundTest()) -> np.ndarray:
    """Per point of sets laid end to end (`lengths` [S] points each): floor, ceiling or wall of its own set."""
    p = np.asarray(points_world, np.float64)
    lengths = np.asarray(lengths, np.int64)
    seg = np.repeat(np.arange(lengths.size), lengths)
    out = (p[:, 2] < floor_z_m + test.floor_band_m) | (p[:, 2] > cam_z_world + test.ceiling_above_cam_m)
    active = np.ones(lengths.size, bool)
    offsets = np.zeros(lengths.size, np.int64)
    for _ in range(test.max_walls):
        rest = np.flatnonzero(~out & active[seg])
        sizes = np.bincount(seg[rest], minlength=lengths.size)
        active &= sizes >= 6
        rest = rest[active[seg[rest]]]
        if rest.size == 0:
            break
        ids = np.flatnonzero(active)
        local = np.searchsorted(ids, seg[rest])
        wall, after = _wall_round(p[rest], local, sizes[ids], offsets[ids], test)
        out[rest[wall]] = True
        offsets[ids] = after
        found = np.zeros(lengths.size, bool)
        found[seg[rest[wall]]] = True
        active &= found
    return out


def structure_mask(points_world: np.ndarray, cam_z_world: float, floor_z_m: float,
                   test: BackgroundTest = BackgroundTest()) -> np.ndarray:
    """Per point of one set: True where it is floor, ceiling or wall (see the module docstring)."""
    p = np.asarray(points_world, np.float64).reshape(-1, 3)
    return structure_flags(p, np.array([p.shape[0]]), cam_z_world, floor_z_m, test)


def background_of(points_mem: np.ndarray, lengths: np.ndarray, dz: float, cam_z_world: float, floor_z_m: float,
                  test: BackgroundTest = BackgroundTest()) -> np.ndarray:
    """[S] bool: which sets laid end to end (memory-frame points, world z = z + `dz`) are floor/wall/ceiling."""
    lengths = np.asarray(lengths, np.int64)
    out = np.zeros(lengths.size, bool)
    if lengths.sum() == 0:
        return out
    pw = np.asarray(points_mem, np.float64).copy()
    pw[:, 2] += dz
    flags = structure_flags(pw, lengths, cam_z_world, floor_z_m, test)
    full = lengths > 0
    counts = np.add.reduceat(flags, _starts(lengths)[full])
    out[full] = counts / lengths[full] >= test.min_share
    return out


def background_segments(point_sets: list[np.ndarray], dz: float, cam_z_world: float, floor_z_m: float,
                        test: BackgroundTest = BackgroundTest()) -> np.ndarray:
    """[G] bool: which segments (memory-frame point sets, world z = z + `dz`) are floor/wall/ceiling."""
    lengths = np.array([len(s) for s in point_sets], np.int64)
    if lengths.sum() == 0:
        return np.zeros(len(point_sets), bool)
    pts = np.concatenate([np.asarray(s, np.float64).reshape(-1, 3) for s in point_sets])
    return background_of(pts, lengths, dz, cam_z_world, floor_z_m, test)
