"""Frustum culling test (paper Eq. 2, reference §3) for a set of stored points against one depth frame."""

from __future__ import annotations

import numpy as np


def frustum_cull_mask(
    points_mem: np.ndarray,
    T_mem_cam: np.ndarray,
    K: np.ndarray,
    depth_m: np.ndarray,
    far_m: float = 3.0,
    noise_m: float = 0.1,
    near_m: float = 0.0,
) -> np.ndarray:
    """True for points to remove: `near < z_c < min(d(u,v) + noise, far)` with d > 0 at their pixel.

    The pixel of a point is the nearest one to its projection (`round(fx x/z + cx)`, OpenCV integer pixel centres);
    points projecting outside the image, with z_c <= near, or onto invalid depth (0) are kept.
    """
    n = points_mem.shape[0]
    out = np.zeros(n, dtype=bool)
    if n == 0:
        return out
    R = T_mem_cam[:3, :3]
    t = T_mem_cam[:3, 3]
    # camera coordinates: R^T (p - t); only z first, to drop most points cheaply
    Rt = R.T.astype(np.float32)
    shift = (-(R.T @ t)).astype(np.float32)
    z = points_mem @ Rt[2] + shift[2]
    cand = np.flatnonzero((z > near_m) & (z < far_m))
    if cand.size == 0:
        return out
    p = points_mem[cand]
    zc = z[cand]
    inv = 1.0 / zc
    x = (p @ Rt[0] + shift[0]) * inv
    y = (p @ Rt[1] + shift[1]) * inv
    h, w = depth_m.shape
    u = np.floor(np.float32(K[0, 0]) * x + np.float32(K[0, 2] + 0.5))
    v = np.floor(np.float32(K[1, 1]) * y + np.float32(K[1, 2] + 0.5))
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    idx = np.flatnonzero(inside)
    d = depth_m[v[idx].astype(np.intp), u[idx].astype(np.intp)]
    hit = (d > 0) & (zc[idx] < d + np.float32(noise_m))
    out[cand[idx[hit]]] = True
    return out
