"""Issue 18: the reference profile's culling at the edges (dynam3d-reference.md §3, §1.2 step 4) on constructed points.

Spec formulas: u = trunc(fx Xc/Zc + cx) (toward zero), in-frustum 0 < Zc <= 3.0 and 0 <= u <= W-1, zero depth
replaced by its column's maximum before `Zc < D + 0.1`. The paper profile keeps nearest pixel, a strict far bound and
never culls over an invalid pixel.
"""

from __future__ import annotations

import numpy as np

from runtime.compat import get_compat
from runtime.memory.cull import fill_depth_holes, frustum_cull_mask

W, H, F = 16, 12, 10.0
K = np.array([[F, 0, 8.0], [0, F, 6.0], [0, 0, 1]])  # cx = W/2 as in the reference (§2.4)
T = np.eye(4)  # camera = memory frame (x right, y down, z forward)


def flags(name: str) -> dict:
    p = get_compat(name)
    return {"trunc_pixels": p.cull_trunc_pixels, "far_inclusive": p.cull_far_inclusive,
            "fill_holes": p.cull_fill_holes}


def at_pixel(u: float, v: float, z: float) -> np.ndarray:
    """A point whose projection is exactly (u, v) at depth z (float32 like the store)."""
    return np.array([[(u - K[0, 2]) * z / F, (v - K[1, 2]) * z / F, z]], np.float32)


def test_projection_between_minus_one_and_zero_is_truncated_to_pixel_zero():
    depth = np.full((H, W), 2.0, np.float32)
    p = at_pixel(-0.6, 3.0, 1.5)
    assert frustum_cull_mask(p, T, K, depth, **flags("reference"))[0]  # trunc(-0.6) = 0: inside, culled
    assert not frustum_cull_mask(p, T, K, depth, **flags("paper"))[0]  # floor(-0.6 + 0.5) = -1: outside, kept
    far_left = at_pixel(-1.2, 3.0, 1.5)
    assert not frustum_cull_mask(far_left, T, K, depth, **flags("reference"))[0]  # trunc(-1.2) = -1: outside


def test_truncation_picks_the_pixel_whose_depth_is_compared():
    """u = 4.7: the reference reads pixel 4, the paper profile pixel 5."""
    depth = np.full((H, W), 2.0, np.float32)
    depth[:, 4] = 1.0  # a nearer surface at column 4 only: a point at 1.5 m is behind it (kept) there
    p = at_pixel(4.7, 3.0, 1.5)
    assert not frustum_cull_mask(p, T, K, depth, **flags("reference"))[0]
    assert frustum_cull_mask(p, T, K, depth, **flags("paper"))[0]


def test_far_bound_is_inclusive_in_reference_only():
    depth = np.full((H, W), 5.0, np.float32)
    p = np.array([[0.0, 0.0, 3.0]], np.float32)  # exactly at Delta = 3.0 m, on the optical axis
    assert frustum_cull_mask(p, T, K, depth, far_m=3.0, **flags("reference"))[0]
    assert not frustum_cull_mask(p, T, K, depth, far_m=3.0, **flags("paper"))[0]
    beyond = np.array([[0.0, 0.0, np.nextafter(np.float32(3.0), np.float32(4.0))]], np.float32)
    assert not frustum_cull_mask(beyond, T, K, depth, far_m=3.0, **flags("reference"))[0]


def test_zero_depth_takes_its_columns_max_and_is_culled_against():
    depth = np.full((H, W), 1.0, np.float32)
    depth[:, 5] = 0.0
    depth[2, 5] = 2.5  # column 5: max 2.5, every other pixel of it invalid
    filled = fill_depth_holes(depth)
    assert filled.dtype == np.float32
    np.testing.assert_array_equal(filled[:, 5], np.full(H, 2.5, np.float32))
    np.testing.assert_array_equal(filled[:, 4], depth[:, 4])
    p = at_pixel(5.2, 8.0, 2.0)  # lands on an invalid pixel of column 5; 2.0 < 2.5 + 0.1
    assert frustum_cull_mask(p, T, K, depth, **flags("reference"))[0]
    assert not frustum_cull_mask(p, T, K, depth, **flags("paper"))[0]
    empty = np.zeros((H, W), np.float32)  # a column with no valid pixel stays invalid: never culled
    assert not frustum_cull_mask(p, T, K, empty, **flags("reference"))[0]


def test_reference_test_is_the_spec_formula_in_float32_on_random_points():
    rng = np.random.default_rng(3)
    depth = rng.uniform(0.5, 3.5, (H, W)).astype(np.float32)
    depth[rng.random((H, W)) < 0.2] = 0.0
    pts = np.stack([rng.uniform(-2, 2, 4000), rng.uniform(-1.5, 1.5, 4000), rng.uniform(-0.5, 3.5, 4000)], 1)
    pts = pts.astype(np.float32)
    got = frustum_cull_mask(pts, T, K, depth, **flags("reference"))
    d = fill_depth_holes(depth)
    x, y, z = (pts[:, i] for i in range(3))
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.trunc(np.float32(F) * x / z + np.float32(8.0))
        v = np.trunc(np.float32(F) * y / z + np.float32(6.0))
    inside = (z > 0) & (z <= 3.0) & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    want = np.zeros(len(pts), bool)
    i = np.flatnonzero(inside)
    dv = d[v[i].astype(int), u[i].astype(int)]
    want[i] = (dv > 0) & (z[i] < dv + np.float32(0.1))
    np.testing.assert_array_equal(got, want)
    assert want.sum() > 100 and (~want).sum() > 100


def test_voxel_gather_reaches_the_pixels_truncation_keeps():
    """The memory only tests points of the voxels `frustum_voxels` returns: with truncation the image reaches to
    pixel -1 (a projection in (-1, 0) is pixel 0), so a voxel wholly between -1 and -0.5 px must be gathered."""
    from runtime.memory.index import VoxelIndex

    idx = VoxelIndex(voxel_m=0.004)
    p = at_pixel(-0.8, 6.0, 2.0)  # at 2 m one pixel is 2 cm: the 4 mm voxel lies within (-1, -0.5) px
    codes = idx.codes_of(p)
    idx.insert(np.array([0]), codes, p)
    assert codes[0] not in idx.frustum_voxels(T, K, W, H, 3.0, margin_px=0.5)
    assert codes[0] in idx.frustum_voxels(T, K, W, H, 3.0, margin_px=1.0)


def test_paper_profile_reads_the_pixel_a_boundary_cell_read_its_depth_from():
    """A cell centre on a pixel boundary (continuous u = 5.0, OpenCV 4.5) read its depth from pixel 5; the point made
    from it projects back a float32 rounding error short of 4.5 and must still be compared with pixel 5."""
    depth = np.full((H, W), 2.0, np.float32)
    depth[:, 4] = 0.0  # the pixel to the left is invalid: comparing with it would keep the point forever
    p = at_pixel(4.5 - 2e-5, 3.0, 1.5)
    assert frustum_cull_mask(p, T, K, depth, **flags("paper"))[0]
    q = at_pixel(4.49, 3.0, 1.5)  # a real sub-pixel offset still reads pixel 4
    assert not frustum_cull_mask(q, T, K, depth, **flags("paper"))[0]
