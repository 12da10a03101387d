"""Weight-free, class-agnostic segments from colour and depth, for robots and tests without FastSAM weights.

The image is reduced to a working size (320x240 for VGA), then neighbouring pixels are *cut* apart where the depth
jumps (relative to the depth, so far surfaces are not shattered), where surface normals from the depth turn sharply,
or where the CIELAB colour changes by more than a threshold. Pixels with a cut to their right or lower neighbour
form a one-pixel boundary; OpenCV's 4-connected components of the rest are the segments. Boundary pixels and
regions smaller than `min_area_frac` of the image join the nearest segment (`distanceTransformWithLabels`).

Regions then join where they meet without a depth step (a step within a pixel of their boundary counts) at a flat
or convex edge and their mean colours match by a shading-tolerant CIELAB test (chroma distance and lightness ratio:
a box's shaded side joins its lit top, a black car stays apart from a white floor), or where they form a repeating
pattern (each of two unlike regions has several neighbours like the other: checker squares, stripes). Two small
regions join as parts of one object at a convex crease whatever their colours, and at a concave one when their
colours match; large ones (floor, walls) never join across a concave crease. Last, a region behind one that frames
most of its boundary, of a similar colour, joins it (a shelf's compartments seen through its frame). The label
image is scaled back to full resolution. Runs in about 10 ms CPU per VGA frame on one core.
"""

from __future__ import annotations

import cv2
import numpy as np

from runtime.errors import FrameError
from runtime.geometry.crop import CropGeometry
from runtime.perception.segmenter_config import SegmenterConfig

__all__ = ["DepthColorSegmenter", "SegmenterConfig", "best_match_iou", "labels_to_cells", "segment_image"]


def _points_normals(depth: np.ndarray, K: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Camera-frame point planes (x, y, z) and unit normal planes facing the camera (central differences, 0 where
    depth is 0). Kept as separate contiguous planes: per-plane arithmetic is several times faster than [h,w,3]."""
    h, w = depth.shape
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    u = ((np.arange(w, dtype=np.float32) - np.float32(cx)) / np.float32(fx))[None, :]
    v = ((np.arange(h, dtype=np.float32) - np.float32(cy)) / np.float32(fy))[:, None]
    x, y, z = u * depth, v * depth, depth
    du = [np.zeros_like(depth) for _ in range(3)]
    dv = [np.zeros_like(depth) for _ in range(3)]
    for i, c in enumerate((x, y, z)):
        du[i][:, 1:-1] = c[:, 2:] - c[:, :-2]
        dv[i][1:-1] = c[2:] - c[:-2]
    n0 = dv[1] * du[2] - dv[2] * du[1]
    n1 = dv[2] * du[0] - dv[0] * du[2]
    n2 = dv[0] * du[1] - dv[1] * du[0]
    norm = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    facing = n0 * x + n1 * y + n2 * z
    scale = np.where((norm > 1e-12) & (depth > 0), np.where(facing > 0, -1.0, 1.0) / np.maximum(norm, 1e-12), 0.0)
    scale = scale.astype(np.float32)
    return [x, y, z], [n0 * scale, n1 * scale, n2 * scale]


def _dense(labels: np.ndarray) -> np.ndarray:
    """Renumber non-negative int labels to 0..K-1 keeping their order (a lookup table, no sort)."""
    present = np.bincount(labels.ravel()) > 0
    lut = (np.cumsum(present) - 1).astype(np.int32)
    return lut[labels]


def _default_K(width: int, height: int) -> np.ndarray:
    """A D435-like pinhole (horizontal FOV ~69 deg) for callers without intrinsics."""
    f = 0.72 * width
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]], np.float64)


def _region_sums(cc: np.ndarray, k: int, pts: list[np.ndarray], normals: list[np.ndarray],
                 lab: list[np.ndarray]) -> np.ndarray:
    """[k, 11] per-region sums: pixel count, valid-depth count, point (3), normal (3), Lab (3)."""
    flat = cc.ravel()
    cols = [np.bincount(flat, minlength=k).astype(np.float64), np.bincount(flat, weights=(pts[2] > 0).ravel(),
                                                                           minlength=k)]
    cols += [np.bincount(flat, weights=c.ravel(), minlength=k) for c in (*pts, *normals, *lab)]
    return np.stack(cols, 1)


def _region_means(sums: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(count, valid count, mean point, mean unit normal, mean Lab) from `_region_sums`."""
    cnt, vcnt = sums[:, 0], sums[:, 1]
    cen = sums[:, 2:5] / np.maximum(vcnt, 1)[:, None]
    nrm = sums[:, 5:8] / np.maximum(np.linalg.norm(sums[:, 5:8], axis=1, keepdims=True), 1e-9)
    col = sums[:, 8:11] / np.maximum(cnt, 1)[:, None]
    return cnt, vcnt, cen, nrm, col


def _edges(cc: np.ndarray, k: int, jump_x: np.ndarray, jump_y: np.ndarray):
    """Shared boundary length and depth-step count per unordered region pair (flat key lo * k + hi), and the image
    border length per region."""
    a = np.concatenate([cc[:, :-1].ravel(), cc[:-1].ravel()])
    b = np.concatenate([cc[:, 1:].ravel(), cc[1:].ravel()])
    j = np.concatenate([jump_x.ravel(), jump_y.ravel()])
    diff = a != b
    lo, hi, j = np.minimum(a, b)[diff], np.maximum(a, b)[diff], j[diff]
    key = lo.astype(np.int64) * k + hi
    keys, inv = np.unique(key, return_inverse=True)
    length = np.bincount(inv)
    jumps = np.bincount(inv, weights=j)
    border = np.bincount(np.concatenate([cc[0], cc[-1], cc[:, 0], cc[:, -1]]), minlength=k)
    return keys, length, jumps, border


class _UnionFind:
    def __init__(self, k: int) -> None:
        self.parent = np.arange(k)

    def find(self, x: int) -> int:
        parent = self.parent
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    def union(self, a: int, b: int) -> None:
        self.parent[self.find(a)] = self.find(b)

    def roots(self) -> np.ndarray:
        return np.array([self.find(i) for i in range(len(self.parent))])


def _similar(col: np.ndarray, cfg: SegmenterConfig, scale: float = 1.0) -> np.ndarray:
    """[k, k] perceptual colour match of region mean Lab colours that tolerates shading: chroma (a, b) within
    merge_chroma and, with merge_lab, a lightness ratio within what the light falling on two faces of one object
    makes (a black car is not the white floor; a box's shaded side is its lit top)."""
    ab = col[:, 1:3]
    ok = np.linalg.norm(ab[:, None] - ab[None], axis=2) <= cfg.merge_chroma * scale
    if cfg.merge_lab:
        L = col[:, 0] + 8.0
        ok &= np.minimum(L[:, None], L[None]) / np.maximum(L[:, None], L[None]) >= cfg.lightness_ratio_min**scale
    return ok


def _merge_regions(
    cc: np.ndarray,
    pts: list[np.ndarray],
    normals: list[np.ndarray],
    lab: list[np.ndarray],
    jump_x: np.ndarray,
    jump_y: np.ndarray,
    cfg: SegmenterConfig,
) -> np.ndarray:
    """Join adjacent regions that meet without a depth step at a convex (or flat) edge when their colours match or
    when they form a repeating pattern (checker squares, stripes); then join regions seen through another (a shelf's
    compartments): never a wall and the floor (a concave edge), nor an object and what lies behind it."""
    k = int(cc.max()) + 1
    if k < 2:
        return cc
    sums = _region_sums(cc, k, pts, normals, lab)
    cnt, vcnt, cen, nrm, col = _region_means(sums)
    keys, length, jumps, _ = _edges(cc, k, jump_x, jump_y)
    uf = _UnionFind(k)
    sim = _similar(col, cfg)
    cos_flat = np.cos(np.deg2rad(10.0))
    geo: list[tuple[int, int]] = []
    for kk, ln, jp in zip(keys.tolist(), length.tolist(), jumps.tolist()):
        r1, r2 = divmod(kk, k)
        if ln < cfg.min_edge_px or jp > cfg.max_jump_frac * ln:
            continue
        if vcnt[r1] < 0.5 * cnt[r1] or vcnt[r2] < 0.5 * cnt[r2]:
            continue
        if float(nrm[r1] @ nrm[r2]) < cos_flat:
            v = cen[r1] - cen[r2]
            conv = float((nrm[r1] - nrm[r2]) @ v) / max(float(np.linalg.norm(v)), 1e-6)
            if conv < cfg.convex_min:
                if max(cnt[r1], cnt[r2]) < cfg.part_max_frac * cc.size and sim[r1, r2]:
                    uf.union(r1, r2)  # two small faces of a like colour in a concave crease: parts of one object
                continue
            if cfg.convex_any_colour and max(cnt[r1], cnt[r2]) < cfg.part_max_frac * cc.size:
                uf.union(r1, r2)  # two small faces at a convex crease: one object, whatever their colours
        geo.append((r1, r2))
    nbrs: dict[int, list[int]] = {}
    for r1, r2 in geo:
        nbrs.setdefault(r1, []).append(r2)
        nbrs.setdefault(r2, []).append(r1)
    for r1, r2 in geo:
        if sim[r1, r2]:
            uf.union(r1, r2)
        elif cfg.pattern_min > 0:
            n1 = int(sim[nbrs[r1], r2].sum())
            n2 = int(sim[nbrs[r2], r1].sum())
            if n1 >= cfg.pattern_min and n2 >= cfg.pattern_min:
                uf.union(r1, r2)
    roots = uf.roots()
    if cfg.enclosed_frac <= 0:
        return roots[cc]
    lut = _dense(roots)
    k_g = int(lut.max()) + 1
    group_sums = np.stack([np.bincount(lut, weights=sums[:, i], minlength=k_g) for i in range(sums.shape[1])], 1)
    return _merge_enclosed(lut[cc], group_sums, jump_x, jump_y, cfg)


def _merge_enclosed(
    g: np.ndarray, sums: np.ndarray, jump_x: np.ndarray, jump_y: np.ndarray, cfg: SegmenterConfig
) -> np.ndarray:
    """A region behind another that frames most of its boundary, of a similar colour, is seen through it (a shelf's
    compartment through its frame): join them. Regions on the image border are never framed."""
    k = len(sums)
    if k < 2:
        return g
    cnt, vcnt, cen, _, col = _region_means(sums)
    keys, length, _, border = _edges(g, k, jump_x, jump_y)
    total = border.astype(np.float64).copy()
    lo, hi = keys // k, keys % k
    np.add.at(total, lo, length)
    np.add.at(total, hi, length)
    uf = _UnionFind(k)
    sim = _similar(col, cfg, scale=2.0)
    for a, b, ln in zip(lo.tolist(), hi.tolist(), length.tolist()):
        for inner, outer in ((a, b), (b, a)):
            if ln < cfg.enclosed_frac * total[inner] or vcnt[inner] < 0.5 * cnt[inner]:
                continue
            if cen[inner, 2] <= cen[outer, 2] or not sim[inner, outer]:
                continue
            uf.union(inner, outer)
    return uf.roots()[g]


def _texture_blobs(
    cc: np.ndarray, n_cc: int, unlabeled: np.ndarray, small_px: np.ndarray, step: np.ndarray, min_area: int,
    min_pieces: int = 6,
) -> tuple[np.ndarray, np.ndarray]:
    """A fine pattern (a checker too far away for its squares to pass `min_area`) leaves a solid patch of small regions
    and cuts; rather than fill it from whatever lies nearest, each such patch larger than `min_area`, bounded by depth
    steps and with one-pixel cut lines opened away, made mostly of `min_pieces` or more small regions, becomes a
    region of its own."""
    blob = cv2.morphologyEx((unlabeled & ~step).astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n_b, bl, stats, _ = cv2.connectedComponentsWithStats(blob, connectivity=4)
    keep = stats[:, cv2.CC_STAT_AREA] >= min_area
    keep[0] = False
    if not keep.any():
        return cc, unlabeled
    inside = (bl > 0) & small_px  # a pattern: several small regions make most of the patch
    pairs = np.unique(bl[inside].astype(np.int64) * n_cc + cc[inside])
    keep &= np.bincount(pairs // n_cc, minlength=n_b) >= min_pieces
    keep &= np.bincount(bl[inside], minlength=n_b) >= 0.5 * stats[:, cv2.CC_STAT_AREA]
    if not keep.any():
        return cc, unlabeled
    hit = keep[bl]
    return np.where(hit, n_cc + bl, cc), unlabeled & ~hit


def segment_image(
    rgb: np.ndarray, depth_m: np.ndarray, config: SegmenterConfig | None = None, K: np.ndarray | None = None
) -> np.ndarray:
    """Full-resolution int32 label image (0..K-1, every pixel labelled) from RGB uint8, metric depth and intrinsics
    `K` of the full-resolution image (a D435-like guess when None)."""
    cfg = config or SegmenterConfig()
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise FrameError(f"segmenter needs RGB uint8 HxWx3, got {rgb.dtype} {rgb.shape}")
    if depth_m.shape != rgb.shape[:2]:
        raise FrameError(f"segmenter: depth {depth_m.shape} does not match colour {rgb.shape[:2]}")
    H, W = depth_m.shape
    ww = min(cfg.work_width, W)
    wh = max(1, int(round(H * ww / W)))
    if (ww, wh) != (W, H):
        small = cv2.resize(rgb, (ww, wh), interpolation=cv2.INTER_AREA)
        d = cv2.resize(depth_m.astype(np.float32), (ww, wh), interpolation=cv2.INTER_NEAREST)
    else:
        small, d = rgb, depth_m.astype(np.float32)
    lab = [c.astype(np.float32) for c in cv2.split(cv2.cvtColor(small, cv2.COLOR_RGB2LAB))]
    valid = d > 0
    Kw = np.array(K if K is not None else _default_K(W, H), np.float64).copy()
    Kw[0] *= ww / W
    Kw[1] *= wh / H
    pts, n = _points_normals(d, Kw)

    col_x = sum(np.square(c[:, 1:] - c[:, :-1]) for c in lab)
    col_y = sum(np.square(c[1:] - c[:-1]) for c in lab)
    cut_x = col_x > cfg.color_delta**2
    cut_y = col_y > cfg.color_delta**2
    near_x = np.minimum(d[:, 1:], d[:, :-1])
    near_y = np.minimum(d[1:], d[:-1])
    jump_x = np.abs(d[:, 1:] - d[:, :-1]) > cfg.depth_abs_m + cfg.depth_rel * near_x
    jump_y = np.abs(d[1:] - d[:-1]) > cfg.depth_abs_m + cfg.depth_rel * near_y
    jump_x |= valid[:, 1:] != valid[:, :-1]
    jump_y |= valid[1:] != valid[:-1]
    cut_x |= jump_x
    cut_y |= jump_y
    if cfg.normal_deg > 0:
        cos_t = np.float32(np.cos(np.deg2rad(cfg.normal_deg)))
        cut_x |= sum(c[:, 1:] * c[:, :-1] for c in n) < cos_t
        cut_y |= sum(c[1:] * c[:-1] for c in n) < cos_t

    boundary = np.zeros((wh, ww), bool)
    boundary[:, :-1] |= cut_x
    boundary[:-1] |= cut_y
    n_cc, cc, stats, _ = cv2.connectedComponentsWithStats((~boundary).astype(np.uint8), connectivity=4)
    min_area = max(1, int(cfg.min_area_frac * ww * wh))
    small_ids = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] < min_area)
    is_small = np.zeros(n_cc, bool)
    is_small[small_ids] = True
    unlabeled = boundary | is_small[cc]
    step = np.zeros((wh, ww), np.uint8)  # pixels at a depth step
    step[:, :-1] |= jump_x
    step[:, 1:] |= jump_x
    step[:-1] |= jump_y
    step[1:] |= jump_y
    if cfg.texture_blobs:
        cc, unlabeled = _texture_blobs(cc, n_cc, unlabeled, is_small[cc] & ~boundary, step.astype(bool), min_area)
    if unlabeled.all():
        return np.zeros((H, W), np.int32)
    if unlabeled.any():
        _, nearest = cv2.distanceTransformWithLabels(
            unlabeled.astype(np.uint8), cv2.DIST_L2, 3, labelType=cv2.DIST_LABEL_PIXEL
        )
        seeds = cc[~unlabeled]  # DIST_LABEL_PIXEL numbers the zero pixels 1.. in raster order
        cc = seeds[nearest - 1]
    if cfg.merge:
        near = cv2.dilate(step, np.ones((3, 3), np.uint8)).astype(bool)  # a region boundary the fill moved a pixel
        cc = _merge_regions(_dense(cc), pts, n, lab, near[:, :-1] | near[:, 1:], near[:-1] | near[1:], cfg)  # off
    labels = _dense(cc)
    if (ww, wh) != (W, H):
        labels = cv2.resize(labels, (W, H), interpolation=cv2.INTER_NEAREST)
    return labels


def labels_to_cells(labels: np.ndarray, geometry: CropGeometry) -> np.ndarray:
    """[grid, grid] int32 segment map: each cell takes the label under its centre, renumbered 0..K-1 ascending."""
    if labels.shape != (geometry.height, geometry.width):
        want = (geometry.height, geometry.width)
        raise FrameError(f"label image {labels.shape} does not match the crop geometry {want}")
    u, v = geometry.cell_pixels_full()
    _, renum = np.unique(labels[v, u], return_inverse=True)
    return renum.reshape(geometry.grid, geometry.grid).astype(np.int32)


class DepthColorSegmenter:
    """Callable segmenter: (rgb, depth_m) -> full-resolution labels; `cells()` gives the 24x24 map for the memory."""

    name = "depth_color"

    def __init__(self, config: SegmenterConfig | None = None) -> None:
        self.config = config or SegmenterConfig()

    def __call__(self, rgb: np.ndarray, depth_m: np.ndarray, K: np.ndarray | None = None) -> np.ndarray:
        return segment_image(rgb, depth_m, self.config, K)

    def cells(
        self, rgb: np.ndarray, depth_m: np.ndarray, geometry: CropGeometry, K: np.ndarray | None = None
    ) -> np.ndarray:
        return labels_to_cells(self(rgb, depth_m, K), geometry)


def best_match_iou(labels: np.ndarray, gt: np.ndarray, min_area_frac: float = 0.02) -> dict[int, float]:
    """For every ground-truth instance id > 0 covering more than `min_area_frac` of the image: its best IoU with any
    predicted segment. The benchmark's and the test's quality measure."""
    gt = gt.astype(np.int64)
    pred = labels.astype(np.int64)
    n_pred = int(pred.max()) + 1
    n_gt = int(gt.max()) + 1
    joint = np.bincount((gt * n_pred + pred).ravel(), minlength=n_gt * n_pred).reshape(n_gt, n_pred)
    area_gt = joint.sum(1)
    area_pred = joint.sum(0)
    out: dict[int, float] = {}
    for g in range(1, n_gt):
        if area_gt[g] <= min_area_frac * gt.size:
            continue
        inter = joint[g]
        out[g] = float((inter / (area_gt[g] + area_pred - inter)).max())
    return out
