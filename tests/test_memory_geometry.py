"""Cell geometry of the 24x24 grid against the reference formulas (dynam3d-reference.md §2.2), written out here."""

from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.compat import get_compat
from runtime.frames.frame import Frame
from runtime.memory.grid import GridTransform, cell_geometry, grid_depth, memory_pose
from tests.test_memory_support import pose_looking


def habitat_frame(depth: np.ndarray, x: float, y: float, z: float, h: float) -> Frame:
    """A 256x256 HFOV-90 camera (the reference's), heading h in the reference convention (CCW from +Y)."""
    K = np.array([[128.0, 0, 127.5], [0, 128.0, 127.5], [0, 0, 1]])  # cx = 128 in edge coordinates
    T = pose_looking(x, y, z, yaw=h + math.pi / 2)
    rgb = np.zeros((256, 256, 3), np.uint8)
    return Frame(rgb=rgb, depth_m=depth, K=K, stamp_s=0.0, depth_scale_m=0.001, T_world_cam=T)


def reference_cells(d24: np.ndarray, xa: float, ya: float, za: float, h: float):
    """§2.2 verbatim: x = d((c+.5)-12)/12, y = d, z = d(12-(r+.5))/12, s = d/12, theta = h - atan(((c+.5)-12)/12)."""
    pos, theta, scale = [], [], []
    for r in range(24):
        for c in range(24):
            d = float(d24[r, c])
            xc = d * ((c + 0.5) - 12) / 12
            yc = d
            zc = d * (12 - (r + 0.5)) / 12
            pos.append((xa + xc * math.cos(h) - yc * math.sin(h), ya + xc * math.sin(h) + yc * math.cos(h), za + zc))
            theta.append((h - math.atan(((c + 0.5) - 12) / 12)) % (2 * math.pi))
            scale.append(d * 2 / 24)
    return np.array(pos), np.array(theta), np.array(scale)


def test_reference_profile_reproduces_first_row_depth_and_dropped_height():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 6.0, (256, 256)).astype(np.float32)
    depth[0, 64] = 0.0  # a hole on row 0: replaced by the max of the samples (POL:171-186)
    h = 0.7
    frame = habitat_frame(depth, 1.0, -2.0, 1.25, h)
    prof = get_compat("reference")
    T = memory_pose(frame, prof)
    assert T[2, 3] == 0.0  # camera put at floor height (§2.1)
    geom = cell_geometry(frame, T, prof)
    cols = [int(math.floor(r * 256 / 24)) for r in range(24)]
    samples = depth[0, cols].copy()
    samples[samples == 0] = samples.max()
    d24 = np.repeat(samples[:, None], 24, axis=1)  # grid row r constant = D[0, floor(r*256/24)]
    pos, theta, scale = reference_cells(d24, 1.0, -2.0, 0.0, h)
    np.testing.assert_allclose(geom.depth_m.reshape(24, 24), d24, rtol=1e-6)
    np.testing.assert_allclose(geom.points_mem, pos, atol=2e-5)
    ang = np.angle(np.exp(1j * (geom.theta - theta)))
    np.testing.assert_allclose(ang, 0.0, atol=1e-5)
    np.testing.assert_allclose(geom.scale_m, scale, rtol=1e-5)
    assert geom.valid.all()


def test_paper_profile_uses_per_cell_depth_real_height_and_any_intrinsics():
    rng = np.random.default_rng(1)
    H, W = 480, 640
    depth = rng.uniform(0.5, 5.0, (H, W)).astype(np.float32)
    K = np.array([[600.0, 0, 318.2], [0, 605.0, 241.7], [0, 0, 1]])
    T = pose_looking(0.3, 0.4, 1.1, yaw=2.0, pitch_down=0.2)
    frame = Frame(rgb=np.zeros((H, W, 3), np.uint8), depth_m=depth, K=K, stamp_s=0, depth_scale_m=0.001,
                  T_world_cam=T)
    prof = get_compat("paper")
    geom = cell_geometry(frame, memory_pose(frame, prof), prof)
    # independent: crop x in [80, 560), 20 px cells; centre pixel (80 + 20c + 10, 20r + 10); ray through u = 80+20c+9.5
    for r, c in [(0, 0), (5, 17), (23, 23), (12, 3)]:
        d = depth[20 * r + 10, 80 + 20 * c + 10]
        u, v = 80 + 20 * c + 9.5, 20 * r + 9.5
        p_cam = d * np.array([(u - 318.2) / 600.0, (v - 241.7) / 605.0, 1.0])
        p_world = T[:3, :3] @ p_cam + T[:3, 3]
        k = 24 * r + c
        np.testing.assert_allclose(geom.points_mem[k], p_world, atol=1e-5)
        assert geom.scale_m[k] == pytest.approx(d * 20 / 600.0, rel=1e-5)
        ray = T[:3, :3] @ np.array([(u - 318.2) / 600.0, (v - 241.7) / 605.0, 1.0])
        expect = (math.atan2(ray[1], ray[0]) - math.pi / 2) % (2 * math.pi)
        assert abs(np.angle(np.exp(1j * (geom.theta[k] - expect)))) < 1e-5


def test_paper_grid_depth_falls_back_to_block_median_then_invalid():
    depth = np.zeros((48, 48), np.float32)
    depth[0:2, 0:2] = [[0.0, 1.0], [3.0, 2.0]]  # cell (0,0): centre pixel (1,1) = 2.0 is valid
    depth[2:4, 2:4] = [[4.0, 6.0], [5.0, 0.0]]  # cell (1,1): centre (3,3) is a hole -> median of 4,5,6
    g = GridTransform(48, 48)
    d = grid_depth(depth, g, get_compat("paper")).reshape(24, 24)
    assert d[0, 0] == 2.0
    assert d[1, 1] == 5.0
    assert d[5, 5] == 0.0  # no valid pixel: the cell is invalid and will not be stored


def test_grid_crop_is_centred_square():
    g = GridTransform(480, 640)
    cols, rows = g.cell_bounds_px()
    assert (cols[0], cols[-1], rows[0], rows[-1], g.y0) == (80, 560, 0, 480, 0)  # a 480 px square, centred
    u, v = g.cell_centres_px()
    assert u[0] == pytest.approx(80 + 10 - 0.5) and v[-1] == pytest.approx(470 - 0.5)


def test_patch_pos_features_are_camera_relative():
    depth = np.full((256, 256), 2.0, np.float32)
    frame = habitat_frame(depth, 5.0, 5.0, 1.25, 1.0)
    prof = get_compat("paper")
    feats = cell_geometry(frame, memory_pose(frame, prof), prof).patch_pos_features()
    assert feats.shape == (576, 6)
    np.testing.assert_allclose(feats[:, 1], 2.0, rtol=1e-6)  # forward = planar depth, whatever the pose
    k = 24 * 12 + 23  # right-most column: ray yaw to the right, theta_rel = -atan(23.5-12)/12 mod 2pi
    expect = (-math.atan((23.5 - 12) / 12)) % (2 * math.pi)
    assert math.atan2(feats[k, 3], feats[k, 4]) % (2 * math.pi) == pytest.approx(expect, abs=1e-5)
