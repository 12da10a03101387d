"""The depth-to-colour registration as it was before it was made fast (a lexsort z-buffer over every pixel), frozen
as the oracle for tests/test_frames_align.py: runtime.frames.align must give the same arrays, bit for bit.

Do not optimise or edit this file; it is the reference, not the implementation.
"""

from __future__ import annotations

import numpy as np


def _project(P: np.ndarray, K: np.ndarray, coeffs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = P[:, 0] / P[:, 2]
    y = P[:, 1] / P[:, 2]
    if np.any(coeffs):
        k1, k2, p1, p2, k3 = coeffs[:5]
        r2 = x * x + y * y
        f = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        x, y = x * f + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y * f + 2 * p2 * x * y + p1 * (r2 + 2 * y * y)
    return x * K[0, 0] + K[0, 2], y * K[1, 1] + K[1, 2]


def reference_align(
    depth_raw: np.ndarray,
    depth_K: np.ndarray,
    color_K: np.ndarray,
    color_size: tuple[int, int],
    T_color_depth: np.ndarray,
    depth_scale_m: float,
    color_coeffs: np.ndarray | None = None,
) -> np.ndarray:
    """Raw depth (uint16, depth camera) -> raw depth in the colour camera's pixels, shape (height, width) = color_size.

    `T_color_depth` maps points in the depth optical frame into the colour optical frame (metres).
    """
    W, H = color_size
    depth_raw = np.asarray(depth_raw, dtype=np.uint16)
    coeffs = np.zeros(5) if color_coeffs is None else np.asarray(color_coeffs, dtype=np.float64)
    v, u = np.nonzero(depth_raw)
    d = depth_raw[v, u]
    z = d.astype(np.float64) * depth_scale_m
    R, t = T_color_depth[:3, :3], T_color_depth[:3, 3]
    corners = []
    for off in (-0.5, 0.5):
        x = (u + off - depth_K[0, 2]) / depth_K[0, 0] * z
        y = (v + off - depth_K[1, 2]) / depth_K[1, 1] * z
        P = np.stack([x, y, z], axis=1) @ R.T + t
        px, py = _project(P, color_K, coeffs)
        corners.append((np.trunc(px + 0.5).astype(np.int64), np.trunc(py + 0.5).astype(np.int64)))
    (x0, y0), (x1, y1) = corners
    ok = (x0 >= 0) & (y0 >= 0) & (x1 < W) & (y1 < H) & (x1 >= x0) & (y1 >= y0)
    x0, y0, x1, y1, d = x0[ok], y0[ok], x1[ok], y1[ok], d[ok]
    out = np.zeros(H * W, dtype=np.uint16)
    if d.size == 0:
        return out.reshape(H, W)
    idx_parts, d_parts = [], []
    for dy in range(int((y1 - y0).max()) + 1):
        for dx in range(int((x1 - x0).max()) + 1):
            sel = (x1 - x0 >= dx) & (y1 - y0 >= dy)
            idx_parts.append((y0[sel] + dy) * W + x0[sel] + dx)
            d_parts.append(d[sel])
    idx = np.concatenate(idx_parts)
    dd = np.concatenate(d_parts)
    order = np.lexsort((dd, idx))
    idx, dd = idx[order], dd[order]
    first = np.r_[True, idx[1:] != idx[:-1]]
    out[idx[first]] = dd[first]
    return out.reshape(H, W)
