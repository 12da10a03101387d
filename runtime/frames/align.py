"""Depth-to-colour registration in numpy, the same rule as librealsense's `rs.align(rs.stream.color)`.

Each depth pixel's two corners (u -/+ 0.5, v -/+ 0.5) are deprojected at its depth, moved into the colour camera and
projected; the colour pixels between them take the nearest depth (so upsampling leaves no holes). Raw units are kept,
so the aligned image is still lossless in the source's depth scale. Distortion is ignored for zero coefficients (D435
depth and older D435 colour firmware); other coefficients are applied with the Brown-Conrady forward model.

Speed (a 640x480 frame in a few ms, not the 100-500 ms of a lexsort z-buffer): the depth image is walked in bands of
rows so the temporaries stay in cache; each band is cut to the columns whose pixels can land in the colour image (a
bound, see `_windows`); the per-column and per-row ray factors are tables; the z-buffer is `np.minimum.at` on the
flat colour image. Every value goes through the same float64 operations in the same order as before (the rotation a
matmul of (n, 3) rows, which BLAS rounds the same for any n > 1), so the output is bit-identical, also where a corner
lands exactly on a pixel boundary (tests/test_frames_align.py checks it against the old code). A process that has not
yet freed a multi-megabyte array runs glibc's default 128 kB trim threshold and pays page faults for the band
temporaries (about 2x slower); the readers here free one every frame (the float64 step of the depth in metres).
"""

from __future__ import annotations

import numpy as np

BAND_PIXELS = 16384  # depth pixels per band: the float64 temporaries of a band (128 kB each) stay in L2
WINDOW_BLOCK = 32  # columns per block when bounding where a band's pixels can land
EMPTY = np.uint16(65535)  # z-buffer holds raw - 1 (0..65534), so 65535 is "no depth" and wraps to 0 on the way out


def _pixels(P: np.ndarray, t: np.ndarray, K: np.ndarray, coeffs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Colour pixel (trunc(p + 0.5), librealsense's rounding) of rows P + t in the colour camera."""
    Z = P[:, 2] + t[2]
    x = np.add(P[:, 0], t[0])
    y = np.add(P[:, 1], t[1])
    x /= Z  # in place from here: the same operations in the same order, without a fresh array for each
    y /= Z
    if np.any(coeffs):
        k1, k2, p1, p2, k3 = coeffs[:5]
        r2 = x * x + y * y
        f = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        x, y = x * f + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y * f + 2 * p2 * x * y + p1 * (r2 + 2 * y * y)
    for p, f, c in ((x, K[0, 0], K[0, 2]), (y, K[1, 1], K[1, 2])):
        p *= f
        p += c
        p += 0.5
    return x.astype(np.int64), y.astype(np.int64)  # the cast truncates toward zero, as np.trunc did


def _rows(rx: np.ndarray, ry: np.ndarray, u: np.ndarray, v: np.ndarray, z: np.ndarray, R_T: np.ndarray,
          single: bool, work: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """(x, y, z) @ R^T of the listed pixels; one row is padded to two unless it is the image's only pixel (`single`):
    BLAS rounds a one-row product (a vector product) differently from the rows of a matrix product."""
    pad = u.size == 1 and not single
    if pad:
        u, v, z = np.repeat(u, 2), np.repeat(v, 2), np.repeat(z, 2)
    A = work[0][: u.size]
    np.multiply(rx[u], z, out=A[:, 0])
    np.multiply(ry[v], z, out=A[:, 1])
    A[:, 2] = z
    P = np.matmul(A, R_T, out=work[1][: u.size])
    return P[:1] if pad else P


def _splat(zbuf: np.ndarray, row0: np.ndarray, sx: np.ndarray, sy: np.ndarray, d: np.ndarray, W: int) -> None:
    """Keep the nearest depth `d` (raw - 1) over each pixel's colour rectangle: from flat index `row0` (top left),
    `sx` columns and `sy` rows more.

    Offset (dx, dy) is clamped to each pixel's own span: a pixel narrower than dx writes its depth again onto a
    colour pixel it already covers, which a minimum leaves as it is, so no pixel has to be selected out per offset.
    """
    if d.size == 0:
        return
    span_x, span_y = int(sx.max()), int(sy.max())
    even_x, even_y = int(sx.min()) == span_x, int(sy.min()) == span_y  # one span for all (shared intrinsics): no clamp
    x_offsets = [dx if even_x else np.minimum(sx, dx) for dx in range(1, span_x + 1)] if span_x <= 4 else None
    for dy in range(span_y + 1):
        row = row0 if dy == 0 else row0 + (dy * W if even_y else np.minimum(sy, dy) * W)
        np.minimum.at(zbuf, row, d)
        for dx in range(1, span_x + 1):
            np.minimum.at(zbuf, row + (x_offsets[dx - 1] if x_offsets is not None else np.minimum(sx, dx)), d)


def _band(depth: np.ndarray, r0: int, r1: int, c0: int, c1: int, rays: tuple, R_T: np.ndarray, t: np.ndarray,
          K: np.ndarray, coeffs: np.ndarray, color_size: tuple[int, int], depth_scale_m: float, single: bool,
          zbuf: np.ndarray, work: tuple[np.ndarray, np.ndarray]) -> None:
    """Splat the depth pixels of rows r0..r1, columns c0..c1 that land in the colour image into `zbuf`. Both corners
    of every pixel of the window at once (its zero-depth pixels are dropped after); `work`: (n, 3) buffers."""
    W, H = color_size
    raw2 = depth[r0:r1, c0:c1]
    raw = raw2.reshape(-1)
    if single:  # the whole-image product was one row: keep it one row
        cand = np.flatnonzero(raw)
        if cand.size == 0:
            return
        w = c1 - c0
        u, v, z = cand % w + c0, cand // w + r0, raw[cand].astype(np.float64) * depth_scale_m
        (x0, y0), (x1, y1) = (_pixels(_rows(rx, ry, u, v, z, R_T, True, work), t, K, coeffs) for rx, ry in rays)
        raw = raw[cand]
        ok = np.ones(1, dtype=bool)
    else:
        n = raw.size
        z2 = raw2.astype(np.float64) * depth_scale_m
        A, P = work[0][:n], work[1][:n]
        A3 = A.reshape(*raw2.shape, 3)
        A3[:, :, 2] = z2
        corners = []
        for rx, ry in rays:  # the (-0.5, -0.5) and (+0.5, +0.5) corners
            np.multiply(rx[None, c0:c1], z2, out=A3[:, :, 0])
            np.multiply(ry[r0:r1, None], z2, out=A3[:, :, 1])
            corners.append(_pixels(np.matmul(A, R_T, out=P), t, K, coeffs))
        (x0, y0), (x1, y1) = corners
        ok = raw != 0
    for test in (x0 >= 0, y0 >= 0, x1 < W, y1 < H, x1 >= x0, y1 >= y0):
        ok &= test
    sx, sy, row0 = x1 - x0, y1 - y0, y0 * W + x0
    d = raw - np.uint16(1)
    bad = ~ok
    n_bad = np.count_nonzero(bad)
    if n_bad * 8 < ok.size:  # few out: make them write "no depth" from pixel 0 (a no-op) rather than gather the rest
        for a, value in ((row0, 0), (sx, 0), (sy, 0), (d, EMPTY)):
            np.copyto(a, value, where=bad)
    elif n_bad:
        sel = np.flatnonzero(ok)
        row0, sx, sy, d = row0[sel], sx[sel], sy[sel], d[sel]
    _splat(zbuf, row0, sx, sy, d, W)


def _windows(depth: np.ndarray, starts: np.ndarray, ends: np.ndarray, near_rays: tuple, T: np.ndarray,
             K: np.ndarray, color_size: tuple[int, int], depth_scale_m: float) -> list[tuple[int, int] | None]:
    """Per band of rows, the columns [c0, c1) outside of which no valid pixel's near corner can land in the image
    (None: none can). Bounds, not estimates: over a block of columns x the band's rows x the band's depth range, a
    corner's projected x (and y) is largest and smallest at the 8 vertices (for a fixed depth the projection is a
    homography, extreme at a rectangle's corners; along one ray it is monotonic in depth), provided the points are in
    front of the colour camera there, which is checked at the same vertices (the depth there is bilinear). Blocks that
    are not clearly in front are kept; the 1 px margin dwarfs the rounding of either evaluation."""
    W, H = color_size
    rx, ry = near_rays
    h_d, w_d = depth.shape
    z_hi = np.maximum.reduceat(depth.max(axis=1), starts) * depth_scale_m
    lowest = np.minimum.reduceat((depth - np.uint16(1)).min(axis=1), starts)  # 0 wraps to 65535: the valid minimum
    z_lo = (lowest.astype(np.float64) + 1) * depth_scale_m
    edges = np.r_[np.arange(0, w_d, WINDOW_BLOCK), w_d - 1]  # a repeated last edge is an empty block
    zz = np.stack([z_lo, z_hi], axis=1)[:, None, :, None]  # (band, 1, z, 1)
    x = rx[edges][None, None, None, :] * zz  # (band, y, z, edge)
    y = np.stack([ry[starts], ry[ends - 1]], axis=1)[:, :, None, None] * zz
    R, t = T[:3, :3], T[:3, 3]
    X, Y, Z = (R[i, 0] * x + R[i, 1] * y + R[i, 2] * zz + t[i] for i in range(3))
    n = len(starts)

    def per_block(a: np.ndarray, reduce) -> np.ndarray:
        a = reduce(a.reshape(n, 4, -1), axis=1)
        return reduce(np.stack([a[:, :-1], a[:, 1:]]), axis=0)  # block k spans edges k and k + 1

    front = per_block(Z, np.min) > 1e-3 * z_lo[:, None]
    px, py = K[0, 0] * X / Z + K[0, 2], K[1, 1] * Y / Z + K[1, 2]
    inside = ((per_block(px, np.max) > -2.5) & (per_block(px, np.min) < W + 0.5)
              & (per_block(py, np.max) > -2.5) & (per_block(py, np.min) < H + 0.5))
    keep = (inside | ~front) & (z_hi > 0)[:, None]
    out: list[tuple[int, int] | None] = []
    for row in keep:
        k = np.flatnonzero(row)
        out.append(None if k.size == 0 else (int(edges[k[0]]), int(edges[k[-1] + 1]) + 1))
    return out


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
    valid = np.count_nonzero(depth_raw)
    if valid == 0:
        return np.zeros((H, W), dtype=np.uint16)
    single = valid == 1
    band_rows = max(2, BAND_PIXELS // max(w_d, 1))  # >= 2 rows: a band is never a one-row product ...
    starts = np.arange(0, h_d, band_rows)
    if h_d - starts[-1] == 1 and len(starts) > 1 and w_d == 1:  # ... nor is the last one
        starts = starts[:-1]
    ends = np.r_[starts[1:], h_d]
    zbuf = np.full(H * W, EMPTY, dtype=np.uint16)
    # one pair of (n, 3) buffers for every band: fresh ones per band are large enough to be mapped and faulted in anew
    n_max = (band_rows + 1) * w_d + 2
    work = (np.empty((n_max, 3)), np.empty((n_max, 3)))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # zero depth projects to 0/0; masked out
        if single or np.any(coeffs):  # distortion is not monotonic: no windows
            windows = [(0, w_d)] * len(starts)
        else:
            windows = _windows(depth_raw, starts, ends, rays[0], T_color_depth, color_K, (W, H), depth_scale_m)
        for r0, r1, win in zip(starts.tolist(), ends.tolist(), windows, strict=True):
            if win is None:
                continue
            c0, c1 = win
            if (r1 - r0) * (c1 - c0) == 1 and not single:  # one pixel would be a one-row product: widen it
                c0, c1 = (c0, c1 + 1) if c1 < w_d else (c0 - 1, c1)
            _band(depth_raw, r0, r1, c0, c1, rays, R_T, t, color_K, coeffs, (W, H), depth_scale_m, single, zbuf,
                  work)
    zbuf += np.uint16(1)
    return zbuf.reshape(H, W)
