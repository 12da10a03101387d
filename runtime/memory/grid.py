"""The 24x24 patch grid on a real camera frame, as the memory reads it: depth per cell and the ray of each cell.

There is ONE definition of which full-resolution pixels make grid cell (r, c): `runtime.geometry.crop.
CropGeometry` (CLIP's shortest-side resize to 336 then centre crop, 14 px cells). `GridTransform` only derives what
the memory needs from it, so the CLIP tokens, the segment map and the memory's 3D points always describe the same
pixels (at 640x480 the crop is columns 80..559, 20 px per cell). Geometry per cell follows reference §2.2, written
for any K and pose:

* depth d: `paper`: depth at the pixel holding the cell centre (`CropGeometry.cell_pixels_full`); if invalid, the
  median of the valid pixels whose centres fall in the cell; if none, the cell is invalid (not stored). `reference`
  (`depth24_from_first_row`): grid row r takes the depth of the crop's first pixel row at the pixel holding the
  top-left corner of cell column r (crop column floor(r*S/n), POL:339); zeros are replaced by the max of the samples.
* position: `d * K^-1 [u, v, 1]` in the camera through the cell centre (u, v) in OpenCV pixel coordinates, mapped by
  the memory pose (see `memory_pose`).
* region size s = d * w / fx with w the cell's width in full-resolution pixels (the metric width of one cell at
  planar depth d; d/12 at HFOV 90).
* theta: yaw of the viewing ray, counter-clockwise from world +Y (the reference's heading convention, so the learned
  sin/cos inputs see the same angles), in [0, 2pi). theta_rel = theta - camera heading (VLM patch input).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import numpy as np

from runtime.compat import CompatProfile
from runtime.errors import FrameError
from runtime.frames.frame import Frame
from runtime.geometry.crop import CropGeometry

TWO_PI = 2.0 * math.pi
_EPS_PX = 1e-9  # floor() guard for pixel boundaries computed through a float scale


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class GridTransform:
    """The n x n cell grid of a HxW frame, derived from the frame's `CropGeometry` (see module docstring)."""

    height: int
    width: int
    n: int = 24
    model_size: int = 336

    @classmethod
    def from_crop(cls, geometry: CropGeometry) -> GridTransform:
        """The memory's view of a perception crop geometry (same pixels, same cells)."""
        return cls(geometry.height, geometry.width, geometry.grid, geometry.crop_size)

    @cached_property
    def geometry(self) -> CropGeometry:
        return CropGeometry.for_image(self.width, self.height, self.model_size, self.n)

    @cached_property
    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        g = self.geometry
        mid_u, mid_v = (int(x) for x in np.floor(g.crop_to_full(g.crop_size / 2.0, g.crop_size / 2.0)))
        cols = g.full_pixel_to_cell(np.arange(self.width), np.full(self.width, mid_v))[1]
        rows = g.full_pixel_to_cell(np.full(self.height, mid_u), np.arange(self.height))[0]
        out = []
        for cells in (cols, rows):
            after = (cells < 0) & (np.arange(cells.size) > np.argmax(cells >= 0))
            out.append(np.searchsorted(np.where(after, self.n, cells), np.arange(self.n + 1), side="left"))
        return out[0].astype(np.int64), out[1].astype(np.int64)

    def cell_bounds_px(self) -> tuple[np.ndarray, np.ndarray]:
        """(col_edges, row_edges), each [n+1]: cell c spans full-resolution columns [col_edges[c], col_edges[c+1]),
        the pixels whose centres `CropGeometry` maps into it."""
        return self._bounds

    @property
    def y0(self) -> int:
        return int(self._bounds[1][0])

    @property
    def cell_width_px(self) -> float:
        """Width of one cell in full-resolution pixels (S/n)."""
        return self.geometry.cell_px / self.geometry.scale_xy[0]

    def cell_centres_px(self) -> tuple[np.ndarray, np.ndarray]:
        """(u, v) of the n*n cell centres in full-resolution OpenCV pixel coordinates, row-major (CLIP token order)."""
        return self._centres

    def centre_pixels_px(self) -> tuple[np.ndarray, np.ndarray]:
        """[n,n] integer (u, v) of the pixel holding each cell centre."""
        return self._centre_pixels

    # made once per grid (read-only): every update of a frame size reads the same ones
    @cached_property
    def _centres(self) -> tuple[np.ndarray, np.ndarray]:
        c = self.geometry.cell_centres_full()
        return _frozen(c[..., 0].reshape(-1) - 0.5), _frozen(c[..., 1].reshape(-1) - 0.5)

    @cached_property
    def _centre_pixels(self) -> tuple[np.ndarray, np.ndarray]:
        u, v = self.geometry.cell_pixels_full()
        return _frozen(np.array(u)), _frozen(np.array(v))

    def corner_pixels_px(self) -> tuple[np.ndarray, np.ndarray]:
        """[n] integer columns and rows of the pixels holding the cells' top-left corners (nearest down-sampling)."""
        g = self.geometry
        k = np.arange(self.n) * float(g.cell_px)
        u, v = g.crop_to_full(k, k)
        u = np.clip(np.floor(u + _EPS_PX), 0, self.width - 1).astype(np.int64)
        v = np.clip(np.floor(v + _EPS_PX), 0, self.height - 1).astype(np.int64)
        return u, v

    def check(self, image: np.ndarray) -> None:
        if image.shape[:2] != (self.height, self.width):
            size = (self.height, self.width)
            raise FrameError(f"image {image.shape[:2]} does not match the grid's frame size {size}")


@dataclass
class CellGeometry:
    """Per-cell geometry of one frame (n*n rows, row-major). Invalid cells carry zeros and `valid = False`."""

    valid: np.ndarray  # bool [C]
    depth_m: np.ndarray  # float32 [C] planar depth
    points_cam: np.ndarray  # float32 [C,3] optical frame (x right, y down, z forward)
    points_mem: np.ndarray  # float32 [C,3] memory frame
    theta: np.ndarray  # float32 [C] ray yaw, CCW from +Y, [0, 2pi)
    theta_rel: np.ndarray  # float32 [C] theta - heading, [0, 2pi)
    scale_m: np.ndarray  # float32 [C]
    heading: float  # camera heading (reference convention)
    _patch_pos: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

    def patch_pos_features(self) -> np.ndarray:
        """The VLM's 6-d patch input [x right, y forward, z up, sin theta_rel, cos theta_rel, s] (reference §7.2).

        Computed once per geometry and returned read-only (a reader thread may have made it ahead of the step)."""
        if self._patch_pos is None:
            p = self.points_cam
            pos = np.stack(
                [p[:, 0], p[:, 2], -p[:, 1], np.sin(self.theta_rel), np.cos(self.theta_rel), self.scale_m], axis=1
            ).astype(np.float32)
            pos.flags.writeable = False
            self._patch_pos = pos
        return self._patch_pos


def memory_pose(frame: Frame, profile: CompatProfile, floor_z_m: float = 0.0) -> np.ndarray:
    """T_mem_cam: the camera pose the memory uses. `drop_camera_height` puts the camera at floor height (§2.1, §11.11).

    The floor height is `frame.T_world_base`'s z where the loop provides the base pose, else `floor_z_m`.
    """
    if frame.T_world_cam is None:
        from runtime.errors import PoseError

        raise PoseError(f"{frame.source or 'frame'} #{frame.index}: no pose (T_world_cam is None); join poses first")
    T = np.array(frame.T_world_cam, dtype=np.float64)
    if profile.drop_camera_height:
        base = frame.T_world_base
        T[2, 3] = float(np.asarray(base)[2, 3]) if base is not None else floor_z_m
    return T


def heading_of(T_mem_cam: np.ndarray) -> float:
    """Camera heading in the reference convention: yaw of the optical axis, CCW from +Y."""
    fwd = T_mem_cam[:3, 2]
    return math.atan2(fwd[1], fwd[0]) - math.pi / 2.0


def grid_depth(depth_m: np.ndarray, grid: GridTransform, profile: CompatProfile) -> np.ndarray:
    """The n*n cell depths (row-major, 0 = invalid) following the profile (see module docstring)."""
    grid.check(depth_m)
    n = grid.n
    if profile.depth24_from_first_row:
        cols, _ = grid.corner_pixels_px()
        samples = depth_m[grid.y0, cols].astype(np.float32)  # one per grid row
        fill = samples.max() if samples.size else 0.0
        samples = np.where(samples > 0, samples, fill)
        return np.repeat(samples, n).astype(np.float32)
    u, v = grid.centre_pixels_px()
    d = depth_m[v, u].astype(np.float32).reshape(-1)
    holes = np.flatnonzero(d <= 0)
    if holes.size:
        d[holes] = block_medians(depth_m, holes, n, *grid.cell_bounds_px())
    return d


def block_medians(depth_m: np.ndarray, cells: np.ndarray, n: int, col_edges: np.ndarray, row_edges: np.ndarray
                  ) -> np.ndarray:
    """`np.median` of the valid (> 0) pixels of each cell's block (0 where none), all cells in one pass: blocks
    padded to the largest with +inf, sorted, the middle one or two taken (the same float as `np.median`)."""
    at_all, inside = _cell_blocks(n, tuple(col_edges.tolist()), tuple(row_edges.tolist()), depth_m.shape[1])
    block = np.ascontiguousarray(depth_m).reshape(-1).take(at_all[cells])  # = depth_m[rows, cols] per cell
    ok = inside[cells] & (block > 0)
    block[~ok] = np.inf  # in place: `take` made a fresh array, no second one is needed
    block.sort(axis=1)
    vals = block
    count = ok.sum(axis=1)
    at = np.arange(cells.size)
    lo, hi = vals[at, np.maximum(count - 1, 0) // 2], vals[at, np.minimum(count // 2, vals.shape[1] - 1)]
    med = (lo + hi) / vals.dtype.type(2)
    return np.where(count > 0, med, 0.0).astype(np.float32)


@lru_cache(maxsize=8)
def _cell_blocks(n: int, col_edges: tuple[int, ...], row_edges: tuple[int, ...], width: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Per cell (row-major), the flat pixel indices of its block padded to the largest ([n*n, bh*bw], the cell's
    last row / column repeated) and which of them lie in the cell: fixed for a grid, so made once (the per-frame
    index arithmetic was most of `block_medians`' time)."""
    cols_e, rows_e = np.asarray(col_edges, np.int64), np.asarray(row_edges, np.int64)
    cells = np.arange(n * n)
    r, c = np.divmod(cells, n)
    r0, r1, c0, c1 = rows_e[r], rows_e[r + 1], cols_e[c], cols_e[c + 1]
    bh, bw = int((r1 - r0).max()), int((c1 - c0).max())
    rows = r0[:, None] + np.arange(bh)[None, :]
    cols = c0[:, None] + np.arange(bw)[None, :]
    ok = (rows < r1[:, None])[:, :, None] & (cols < c1[:, None])[:, None, :]
    at = np.minimum(rows, r1[:, None] - 1)[:, :, None] * width + np.minimum(cols, c1[:, None] - 1)[:, None, :]
    return _frozen(at.reshape(n * n, -1)), _frozen(ok.reshape(n * n, -1))


@lru_cache(maxsize=8)
def _cell_rays(grid: GridTransform, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """[n*n,3] float64 camera rays (x/z, y/z, 1) of the cell centres: fixed for a camera, so made once."""
    u, v = grid.cell_centres_px()
    xn = (u - cx) / fx
    yn = (v - cy) / fy
    return _frozen(np.stack([xn, yn, np.ones_like(xn)], axis=1))


def cell_geometry(
    frame: Frame, T_mem_cam: np.ndarray, profile: CompatProfile, grid: GridTransform | None = None
) -> CellGeometry:
    """Back-project the grid cells of `frame` with its K into the memory frame (reference §2.2 for any camera)."""
    grid = grid or GridTransform(frame.height, frame.width)
    d = grid_depth(frame.depth_m, grid, profile)
    K = frame.K
    rays = _cell_rays(grid, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))
    valid = d > 0
    pc = rays * d[:, None]
    R = T_mem_cam[:3, :3]
    pm = pc @ R.T + T_mem_cam[:3, 3]
    dirs = rays @ R.T
    theta = np.mod(np.arctan2(dirs[:, 1], dirs[:, 0]) - math.pi / 2.0, TWO_PI)
    heading = heading_of(T_mem_cam)
    theta_rel = np.mod(theta - heading, TWO_PI)
    scale = d * grid.cell_width_px / K[0, 0]
    z = np.float32(0.0)
    if valid.all():  # the usual frame (holes filled by block medians): nothing to zero, casts only
        f32 = np.float32
        return CellGeometry(
            valid=valid, depth_m=d.astype(f32), points_cam=pc.astype(f32), points_mem=pm.astype(f32),
            theta=theta.astype(f32), theta_rel=theta_rel.astype(f32), scale_m=scale.astype(f32), heading=heading,
        )
    return CellGeometry(
        valid=valid,
        depth_m=d.astype(np.float32),
        points_cam=np.where(valid[:, None], pc, z).astype(np.float32),
        points_mem=np.where(valid[:, None], pm, z).astype(np.float32),
        theta=np.where(valid, theta, z).astype(np.float32),
        theta_rel=np.where(valid, theta_rel, z).astype(np.float32),
        scale_m=np.where(valid, scale, z).astype(np.float32),
        heading=heading,
    )
