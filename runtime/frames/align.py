"""Depth-to-colour registration in numpy, the same rule as librealsense's `rs.align(rs.stream.color)`.

Each depth pixel's two corners (u -/+ 0.5, v -/+ 0.5) are deprojected at its depth, moved into the colour camera and
projected; the colour pixels between them take the nearest depth (so upsampling leaves no holes). Raw units are kept,
so the aligned image is still lossless in the source's depth scale. Distortion is ignored for zero coefficients (D435
depth and older D435 colour firmware); other coefficients are applied with the Brown-Conrady forward model.

Speed (a 640x480 frame in a few ms): the depth image is walked in bands of rows so the temporaries stay in cache; the
per-column and per-row ray factors are tables; the far corner is projected only for pixels whose near corner lands in
the image; the z-buffer is `np.minimum.at` on the flat colour image. Every value goes through the same float64
operations in the same order as a per-pixel evaluation (the rotation a matmul of (n, 3) rows, which BLAS rounds the
same for any n > 1), so the output does not change where a corner lands exactly on a pixel boundary.
"""

from __future__ import annotations

import numpy as np

BAND_PIXELS = 8192  # depth pixels per band: the float64 temporaries of a band stay in L2
EMPTY = np.uint16(65535)  # z-buffer holds raw - 1 (0..65534), so 65535 is "no depth" and wraps to 0 on the way out


def _pixels(P: np.ndarray, t: np.ndarray, K: np.ndarray, coeffs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Colour pixel (trunc(p + 0.5), librealsense's rounding) of rows P + t in the colour camera."""
    X, Y, Z = P[:, 0] + t[0], P[:, 1] + t[1], P[:, 2] + t[2]
    x = X / Z
    y = Y / Z
    if np.any(coeffs):
        k1, k2, p1, p2, k3 = coeffs[:5]
        r2 = x * x + y * y
        f = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        x, y = x * f + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y * f + 2 * p2 * x * y + p1 * (r2 + 2 * y * y)
    px = x * K[0, 0] + K[0, 2]
    py = y * K[1, 1] + K[1, 2]
    px += 0.5
    py += 0.5
    return px.astype(np.int64), py.astype(np.int64)  # the cast truncates toward zero, as np.trunc did


def _rows(rx: np.ndarray, ry: np.ndarray, u: np.ndarray, v: np.ndarray, z: np.ndarray, R_T: np.ndarray,
          single: bool) -> np.ndarray:
    """(x, y, z) @ R^T of the listed pixels; one row is padded to two unless it is the image's only pixel (`single`):
    BLAS rounds a one-row product (a vector product) differently from the rows of a matrix product."""
    pad = u.size == 1 and not single
    if pad:
        u, v, z = np.repeat(u, 2), np.repeat(v, 2), np.repeat(z, 2)
    A = np.empty((u.size, 3))
    np.multiply(rx[u], z, out=A[:, 0])
    np.multiply(ry[v], z, out=A[:, 1])
    A[:, 2] = z
    P = A @ R_T
    return P[:1] if pad else P


def _splat(zbuf: np.ndarray, W: int, x0: np.ndarray, y0: np.ndarray, x1: np.ndarray, y1: np.ndarray,
           d: np.ndarray) -> None:
    """Keep the nearest raw - 1 over each pixel's colour rectangle [x0, x1] x [y0, y1].

    Offset (dx, dy) is clamped to each pixel's own span: a pixel narrower than dx writes its depth again onto a
    colour pixel it already covers, which a minimum leaves as it is, so no pixel has to be selected out per offset.
    """
    if d.size == 0:
        return
    sx, sy = x1 - x0, y1 - y0
    row0 = y0 * W + x0
    d = d - np.uint16(1)
    x_offsets = [np.minimum(sx, dx) for dx in range(int(sx.max()) + 1)]
    for dy in range(int(sy.max()) + 1):
        row = row0 + np.minimum(sy, dy) * W if dy else row0
        for dx, off in enumerate(x_offsets):
            np.minimum.at(zbuf, row + off if dx else row, d)


def _band(depth: np.ndarray, r0: int, r1: int, rays: tuple, R_T: np.ndarray, t: np.ndarray, K: np.ndarray,
          coeffs: np.ndarray, color_size: tuple[int, int], depth_scale_m: float, single: bool) -> tuple | None:
    """(x0, y0, x1, y1, raw) of the depth rows r0..r1 that land in the colour image; every pixel's near corner at
    once, the far corner only where the near one is inside."""
    W, H = color_size
    w_d = depth.shape[1]
    raw = depth[r0:r1].reshape(-1)
    if single:  # the whole-image product was one row: keep it one row
        cand = np.flatnonzero(raw)
        if cand.size == 0:
            return None
        u, v, z = cand % w_d, cand // w_d + r0, raw[cand].astype(np.float64) * depth_scale_m
        x0, y0 = _pixels(_rows(*rays[0], u, v, z, R_T, True), t, K, coeffs)
    else:
        z = raw.astype(np.float64) * depth_scale_m
        A = np.empty((raw.size, 3))
        A3 = A.reshape(r1 - r0, w_d, 3)
        rx, ry = rays[0]
        z2 = z.reshape(r1 - r0, w_d)
        np.multiply(rx[None, :], z2, out=A3[:, :, 0])
        np.multiply(ry[r0:r1, None], z2, out=A3[:, :, 1])
        A3[:, :, 2] = z2
        x0, y0 = _pixels(A @ R_T, t, K, coeffs)
    # x0 >= W or y0 >= H fails either x1 < W or x1 >= x0 (same for y): such pixels are out already
    near_ok = (x0 >= 0) & (y0 >= 0) & (x0 < W) & (y0 < H)
    if not single:
        near_ok &= raw != 0
    keep = np.flatnonzero(near_ok)
    if keep.size == 0:
        return None
    x0, y0 = x0[keep], y0[keep]
    if not single:
        cand, z = keep, z[keep]
    else:
        cand, z = cand[keep], z[keep]
    x1, y1 = _pixels(_rows(*rays[1], cand % w_d, cand // w_d + r0, z, R_T, single), t, K, coeffs)
    ok = (x1 < W) & (y1 < H) & (x1 >= x0) & (y1 >= y0)
    if not ok.all():
        sel = np.flatnonzero(ok)
        x0, y0, x1, y1, cand = x0[sel], y0[sel], x1[sel], y1[sel], cand[sel]
    return x0, y0, x1, y1, raw[cand]


def align_depth_to_color(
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
    h_d, w_d = depth_raw.shape
    # (u + off - cx) / fx per column and (v + off - cy) / fy per row, for the near (-0.5) and far (+0.5) corner
    cols, rows = np.arange(w_d), np.arange(h_d)
    rays = tuple(((cols + off - depth_K[0, 2]) / depth_K[0, 0], (rows + off - depth_K[1, 2]) / depth_K[1, 1])
                 for off in (-0.5, 0.5))
    R_T, t = T_color_depth[:3, :3].T, T_color_depth[:3, 3]
    single = np.count_nonzero(depth_raw) == 1
    band_rows = max(2, BAND_PIXELS // max(w_d, 1))  # >= 2 rows: a band is never a one-row product ...
    bands, r0 = [], 0
    with np.errstate(divide="ignore", invalid="ignore"):  # zero depth projects to 0/0 here; it is masked out
        while r0 < h_d:
            r1 = min(r0 + band_rows, h_d)
            if (h_d - r1) * w_d == 1:  # ... nor is the last one
                r1 = h_d
            bands.append(_band(depth_raw, r0, r1, rays, R_T, t, color_K, coeffs, (W, H), depth_scale_m, single))
            r0 = r1
    zbuf = np.full(H * W, EMPTY, dtype=np.uint16)
    bands = [b for b in bands if b is not None]
    if bands:
        _splat(zbuf, W, *(np.concatenate(parts) for parts in zip(*bands)))
    zbuf += np.uint16(1)
    return zbuf.reshape(H, W)
