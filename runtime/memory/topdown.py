"""Top-down picture of a saved memory: points coloured by instance, the 2 m zone grid, the camera path."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _colour(ids: np.ndarray) -> np.ndarray:
    """A stable, well-spread BGR colour per instance id (grey for unowned points)."""
    h = (ids.astype(np.int64) * 2654435761) & 0xFFFFFF
    out = np.stack([(h >> 16) & 255, (h >> 8) & 255, h & 255], axis=1).astype(np.uint8) // 2 + 96
    out[ids < 0] = 160
    return out


def render_topdown(arrays: dict[str, np.ndarray], out: Path, zone_m: float = 2.0, px_per_m: float = 40.0) -> Path:
    """Draw the memory arrays of a .d3m file (x right, y up in the picture) into a PNG."""
    import cv2

    alive = arrays["store.alive"].astype(bool)
    pos = arrays["store.positions"][alive]
    inst = arrays["store.instance"][alive]
    path = arrays["memory.trajectory"]
    allxy = np.vstack([pos[:, :2], path[:, :2]]) if pos.size or path.size else np.zeros((1, 2))
    lo = np.floor(allxy.min(axis=0) / zone_m) * zone_m - zone_m
    hi = np.ceil(allxy.max(axis=0) / zone_m) * zone_m + zone_m
    size = np.minimum(((hi - lo) * px_per_m).astype(int) + 1, 4000)
    scale = (size - 1) / (hi - lo)
    img = np.full((size[1], size[0], 3), 255, np.uint8)

    def to_px(xy: np.ndarray) -> np.ndarray:
        p = (xy - lo) * scale
        return np.stack([p[:, 0], size[1] - 1 - p[:, 1]], axis=1).round().astype(np.int32)

    for x in np.arange(lo[0], hi[0] + 1e-6, zone_m):  # zone grid
        u = int(round((x - lo[0]) * scale[0]))
        cv2.line(img, (u, 0), (u, size[1] - 1), (225, 225, 225), 1)
    for y in np.arange(lo[1], hi[1] + 1e-6, zone_m):
        v = size[1] - 1 - int(round((y - lo[1]) * scale[1]))
        cv2.line(img, (0, v), (size[0] - 1, v), (225, 225, 225), 1)
    if pos.size:
        order = np.argsort(pos[:, 2])  # higher points drawn last
        px = to_px(pos[order, :2])
        ok = (px[:, 0] >= 0) & (px[:, 0] < size[0]) & (px[:, 1] >= 0) & (px[:, 1] < size[1])
        img[px[ok, 1], px[ok, 0]] = _colour(inst[order])[ok]
    zalive = arrays["zones.alive"].astype(bool)
    for z in to_px(arrays["zones.positions"][zalive][:, :2]):
        cv2.drawMarker(img, (int(z[0]), int(z[1])), (200, 120, 0), cv2.MARKER_SQUARE, 8, 1)
    ialive = arrays["instances.alive"].astype(bool)
    for c in to_px(arrays["instances.positions"][ialive][:, :2]):
        cv2.circle(img, (int(c[0]), int(c[1])), 3, (0, 0, 0), 1)
    if path.shape[0] >= 1:
        pts = to_px(path[:, :2]).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], False, (0, 0, 220), 2)
        cv2.circle(img, tuple(int(v) for v in pts[-1, 0]), 5, (0, 0, 220), -1)
    cv2.putText(img, f"{zone_m:g} m grid", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (80, 80, 80), 1)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), img):
        raise OSError(f"could not write {out}")
    return out
