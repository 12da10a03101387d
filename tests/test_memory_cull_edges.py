"""The reference profile's culling at the edges (dynam3d-reference.md §2.4, §3, §1.2 step 4) on constructed points.

Spec formulas: u = trunc(fx Xc/Zc + cx) (toward zero) with the public code's cx = W/2, in-frustum 0 < Zc <= 3.0 and
0 <= u <= W-1, zero depth replaced by its column's maximum before `Zc < D + 0.1` (a column with no depth stays 0 and
is culled against too). The paper profile keeps nearest pixel, a strict far bound and never culls over an invalid
pixel. The culling gets the frame's K as the runtime has it: OpenCV's, cx = (W-1)/2.
"""

from __future__ import annotations

import numpy as np

from runtime.compat import get_compat
from runtime.memory.cull import fill_depth_holes, frustum_cull_mask

W, H, F = 16, 12, 10.0
K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1]])  # the frame's OpenCV K, as the runtime has it
CX_REF, CY_REF = W / 2, H / 2  # the public code's (§2.4)
T = np.eye(4)  # camera = memory frame (x right, y down, z forward)


def flags(name: str) -> dict:
    p = get_compat(name)
    return {"trunc_pixels": p.cull_trunc_pixels, "far_inclusive": p.cull_far_inclusive,
            "fill_holes": p.cull_fill_holes}


def at_pixel(u: float, v: float, z: float) -> np.ndarray:
    """A point whose reference projection `fx x/z + W/2` is (u, v) at depth z (float32 like the store); in the OpenCV
    K it projects to (u - 0.5, v - 0.5), so its nearest pixel is floor(u)."""
    return np.array([[(u - CX_REF) * z / F, (v - CY_REF) * z / F, z]], np.float32)


def test_projection_between_minus_one_and_zero_is_truncated_to_pixel_zero():
    depth = np.full((H, W), 2.0, np.float32)
    p = at_pixel(-0.6, 3.0, 1.5)
    assert frustum_cull_mask(p, T, K, depth, **flags("reference"))[0]  # trunc(-0.6) = 0: inside, culled
    assert not frustum_cull_mask(p, T, K, depth, **flags("paper"))[0]  # nearest pixel of -1.1 (OpenCV): -1, kept
    far_left = at_pixel(-1.2, 3.0, 1.5)
    assert not frustum_cull_mask(far_left, T, K, depth, **flags("reference"))[0]  # trunc(-1.2) = -1: outside


def test_truncation_picks_the_pixel_whose_depth_is_compared():
    """u = 4.7 (reference) is 4.2 in the OpenCV K: both profiles read pixel 4, as the public code does; without the
    half-pixel shift the truncation would read pixel 4 for any reference u in [4.5, 5.5), not [4, 5)."""
    depth = np.full((H, W), 2.0, np.float32)
    depth[:, 4] = 1.0  # a nearer surface at column 4 only: a point at 1.5 m is behind it (kept) there
    for name in ("reference", "paper"):
        for u in (4.7, 4.2):  # OpenCV 4.2 and 3.7: pixel 4, behind its surface, kept
            assert not frustum_cull_mask(at_pixel(u, 3.0, 1.5), T, K, depth, **flags(name))[0]
        for u in (5.2, 3.9):  # pixels 5 and 3: in front of their surface, culled (trunc of the unshifted OpenCV
            # projection would read column 4 for reference u = 5.2, 4.7 in the OpenCV K, and keep it)
            assert frustum_cull_mask(at_pixel(u, 3.0, 1.5), T, K, depth, **flags(name))[0]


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
    depth[:, 7] = 0.0  # column 7 has no valid pixel: depth 0 after the fill, and the reference culls 0 < z < 0 + 0.1
    near = at_pixel(7.5, 8.0, 0.05)
    assert frustum_cull_mask(near, T, K, depth, **flags("reference"))[0]
    assert not frustum_cull_mask(at_pixel(7.5, 8.0, 0.1), T, K, depth, **flags("reference"))[0]  # z = 0 + noise: kept
    assert not frustum_cull_mask(at_pixel(7.5, 8.0, 2.0), T, K, depth, **flags("reference"))[0]
    # the paper profile: a column with no depth is no evidence of free space, nothing there is culled
    assert not frustum_cull_mask(near, T, K, depth, **flags("paper"))[0]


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
        u = np.trunc(np.float32(F) * x / z + np.float32(CX_REF))
        v = np.trunc(np.float32(F) * y / z + np.float32(CY_REF))
    inside = (z > 0) & (z <= 3.0) & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    want = np.zeros(len(pts), bool)
    i = np.flatnonzero(inside)
    dv = d[v[i].astype(int), u[i].astype(int)]
    want[i] = z[i] < dv + np.float32(0.1)
    np.testing.assert_array_equal(got, want)
    assert want.sum() > 100 and (~want).sum() > 100


def test_voxel_gather_reaches_the_pixels_truncation_keeps():
    """The memory only tests points of the voxels `frustum_voxels` returns: with truncation the image reaches to
    reference pixel -1 (a projection in (-1, 0) is pixel 0), which is -1.5 in the frame's OpenCV K, so a voxel wholly
    between -1.5 and -1 px (OpenCV) must be gathered."""
    from runtime.memory.cull import GATHER_MARGIN_PX
    from runtime.memory.index import VoxelIndex

    idx = VoxelIndex(voxel_m=0.004)
    p = at_pixel(-0.75, 6.0, 2.0)  # OpenCV -1.25; at 2 m one pixel is 2 cm: the 4 mm voxel lies within (-1.5, -1) px
    codes = idx.codes_of(p)
    idx.insert(np.array([0]), codes, p)
    depth = np.full((H, W), 3.0, np.float32)
    assert frustum_cull_mask(p, T, K, depth, **flags("reference"))[0]
    assert codes[0] not in idx.frustum_voxels(T, K, W, H, 3.0, margin_px=1.0)
    assert codes[0] in idx.frustum_voxels(T, K, W, H, 3.0, margin_px=GATHER_MARGIN_PX[True])
    assert codes[0] not in idx.frustum_voxels(T, K, W, H, 3.0, margin_px=GATHER_MARGIN_PX[False])


def test_paper_profile_reads_the_pixel_a_boundary_cell_read_its_depth_from():
    """A cell centre on a pixel boundary (continuous u = 5.0, OpenCV 4.5) read its depth from pixel 5; the point made
    from it projects back a float32 rounding error short of 4.5 and must still be compared with pixel 5."""
    depth = np.full((H, W), 2.0, np.float32)
    depth[:, 4] = 0.0  # the pixel to the left is invalid: comparing with it would keep the point forever
    p = at_pixel(5.0 - 2e-5, 3.0, 1.5)
    assert frustum_cull_mask(p, T, K, depth, **flags("paper"))[0]
    q = at_pixel(4.99, 3.0, 1.5)  # a real sub-pixel offset still reads pixel 4
    assert not frustum_cull_mask(q, T, K, depth, **flags("paper"))[0]


def test_reference_matches_the_public_codes_projection_on_a_256_pixel_frame():
    """The public code's K on its 256x256 depth (fx = fy = 128, cx = cy = 128) against the runtime's OpenCV K
    (cx = cy = 127.5): the same culling decision for every point, edge cases concentrated at pixel boundaries, the
    image edges and holes (one column without any depth)."""
    n, f = 256, 128.0
    K_cv = np.array([[f, 0, (n - 1) / 2], [0, f, (n - 1) / 2], [0, 0, 1]])
    rng = np.random.default_rng(26)
    depth = rng.uniform(0.3, 3.5, (n, n)).astype(np.float32)
    depth[rng.random((n, n)) < 0.1] = 0.0
    depth[:, 200] = 0.0
    m = 20000
    u_ref = np.concatenate([rng.integers(-2, n + 2, m) + rng.choice([-1e-3, 1e-3, 0.3, 0.7], m),
                            rng.uniform(-1.5, n + 0.5, m)])
    v_ref = np.concatenate([rng.uniform(-1.5, n + 0.5, m), rng.integers(-2, n + 2, m) + rng.choice([-1e-3, 0.5], m)])
    z = rng.uniform(0.01, 3.2, 2 * m)
    z[:500] = 0.05  # near points, some in the empty column
    u_ref[:200] = 200.5
    pts = np.stack([(u_ref - n / 2) * z / f, (v_ref - n / 2) * z / f, z], 1).astype(np.float32)
    x, y, zf = (pts[:, i] for i in range(3))
    u = np.trunc(np.float32(f) * x / zf + np.float32(n / 2))  # the public code's K and truncation, float32
    v = np.trunc(np.float32(f) * y / zf + np.float32(n / 2))
    inside = (zf > 0) & (zf <= 3.0) & (u >= 0) & (u <= n - 1) & (v >= 0) & (v <= n - 1)
    d = fill_depth_holes(depth)
    want = np.zeros(len(pts), bool)
    i = np.flatnonzero(inside)
    want[i] = zf[i] < d[v[i].astype(int), u[i].astype(int)] + np.float32(0.1)
    got = frustum_cull_mask(pts, T, K_cv, depth, **flags("reference"))
    np.testing.assert_array_equal(got, want)
    assert 1000 < want.sum() < len(pts) - 1000
    assert want[:200].sum() > 50  # the empty column's near points are culled, as the public code does
    # the unshifted truncation (what K_cv - 0.5 px gives now) differs at the edges: the test can see it
    old = frustum_cull_mask(pts, T, K_cv - np.array([[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]]), depth, **flags("reference"))
    assert (old != want).sum() > 100
