"""Frustum culling test (paper Eq. 2, reference §3) for a set of stored points against one depth frame.

Two edge conventions, chosen by the compat profile (`cull_*` flags):

* paper (the project's): nearest pixel `floor(fx x/z + cx + 0.5)`, `near < z < far`, invalid depth (0) never culls;
* reference (the public code, §3 and §1.2 step 4): pixel `trunc(fx x/z + cx)` toward zero (a projection in (-1, 0)
  lands on pixel 0 and is kept), `near < z <= far` inclusive, and zero depth replaced by its column's maximum
  (`preprocess_depth`) before the test, all in float32 as torch evaluates it. The public code's K has `cx = W/2`,
  `cy = H/2` (§2.4), the frame's is OpenCV's (`cx = (W-1)/2` for a centred camera): truncation uses the frame's K
  shifted by +0.5 px, so every point lands on the reference's pixel. A column with no valid pixel keeps depth 0 after
  the hole fill, and the reference then culls `z < 0 + noise` there; so does this profile.

`z <= 0` is outside in both (§12.7). The paper profile never culls over a pixel without depth, a column with no
valid pixel included: no depth is no evidence of free space.
"""

from __future__ import annotations

import numpy as np

PIXEL_EPS = 1e-3  # pixels; far above float32 projection error, far below any real sub-pixel offset
REFERENCE_CX_SHIFT_PX = 0.5  # the public code's cx = W/2 against OpenCV's pixel-centre cx = (W-1)/2
# how far past the image edge (pixels, in the frame's OpenCV K) a point can project and still be tested: nearest pixel
# reaches -0.5; truncation of the shifted projection reaches -1 - 0.5 (a value in (-1, 0) lands on pixel 0)
GATHER_MARGIN_PX = {False: 0.5, True: 1.0 + REFERENCE_CX_SHIFT_PX}


def fill_depth_holes(depth_m: np.ndarray) -> np.ndarray:
    """`preprocess_depth`'s hole filling (reference §1.2 step 2/4): each 0 pixel gets the max of its column (float32).

    A column without any valid pixel stays 0. The max is exact in float32, so this is bit-exact with the reference.
    """
    d = np.asarray(depth_m, np.float32)
    col_max = d.max(axis=0)
    return np.where(d == 0, col_max[None, :], d).astype(np.float32)


def frustum_cull_mask(
    points_mem: np.ndarray,
    T_mem_cam: np.ndarray,
    K: np.ndarray,
    depth_m: np.ndarray,
    far_m: float = 3.0,
    noise_m: float = 0.1,
    near_m: float = 0.0,
    trunc_pixels: bool = False,
    far_inclusive: bool = False,
    fill_holes: bool = False,
) -> np.ndarray:
    """True for points to remove: in the frustum and `z_c < d(u,v) + noise` (paper: with d > 0 at their pixel).

    `K` is the frame's OpenCV intrinsics. Defaults are the paper profile's conventions; the three flags switch to the
    reference's (module docstring).
    """
    n = points_mem.shape[0]
    out = np.zeros(n, dtype=bool)
    if n == 0:
        return out
    if fill_holes:  # the fill of `fill_depth_holes`, applied below to the pixels the candidates land on only
        depth_m = np.asarray(depth_m, np.float32)
    R = T_mem_cam[:3, :3]
    t = T_mem_cam[:3, 3]
    # camera coordinates: R^T (p - t); only z first, to drop most points cheaply
    Rt = R.T.astype(np.float32)
    shift = (-(R.T @ t)).astype(np.float32)
    z = points_mem @ Rt[2] + shift[2]
    in_depth = (z > max(near_m, 0.0)) & ((z <= np.float32(far_m)) if far_inclusive else (z < far_m))
    cand = np.flatnonzero(in_depth)
    if cand.size == 0:
        return out
    p = np.take(points_mem, cand, axis=0)  # = points_mem[cand]; numpy takes small rows faster than it indexes them
    zc = z[cand]
    h, w = depth_m.shape
    if trunc_pixels:  # torch: (fx * Xc / Zc + cx).to(int64) with cx = W/2, float32 throughout
        xc = p @ Rt[0] + shift[0]
        yc = p @ Rt[1] + shift[1]
        u = np.trunc(np.float32(K[0, 0]) * xc / zc + np.float32(K[0, 2] + REFERENCE_CX_SHIFT_PX))
        v = np.trunc(np.float32(K[1, 1]) * yc / zc + np.float32(K[1, 2] + REFERENCE_CX_SHIFT_PX))
        inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    else:
        inv = 1.0 / zc
        x = (p @ Rt[0] + shift[0]) * inv
        y = (p @ Rt[1] + shift[1]) * inv
        # + PIXEL_EPS: a point inserted from a cell centre that lies on a pixel boundary (320x240 frames) projects back
        # a float32 rounding error to either side of it; the cell read its depth from the pixel to the right/below
        u = np.floor(np.float32(K[0, 0]) * x + np.float32(K[0, 2] + 0.5 + PIXEL_EPS))
        v = np.floor(np.float32(K[1, 1]) * y + np.float32(K[1, 2] + 0.5 + PIXEL_EPS))
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    idx = np.flatnonzero(inside)
    ui = u[idx].astype(np.intp)
    d = depth_m[v[idx].astype(np.intp), ui]
    if fill_holes:
        d = np.where(d == 0, depth_m.max(axis=0)[ui], d)
    hit = zc[idx] < d + np.float32(noise_m)
    if not fill_holes:  # the reference culls even where a column had no depth at all (d = 0 after the fill)
        hit &= d > 0
    out[cand[idx[hit]]] = True
    return out
