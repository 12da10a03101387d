"""The 24x24 patch grid on a real camera frame, shared by perception (CLIP input, segment map) and the memory.

The reference feeds a square 336x336 image (HFOV 90) to CLIP. On a real camera the model image is the square centre
crop of side S = min(H, W) of the full-resolution colour frame, resized to 336x336; grid cell (r, c) is the block
`rows y0 + [r*S/n, (r+1)*S/n)`, `cols x0 + [c*S/n, (c+1)*S/n)` of the full-resolution frame (n = 24). Its ray goes
through the block centre `u = x0 - 0.5 + (c + 0.5) S/n` (OpenCV K: integer pixel centres), so the back-projection
uses the frame's own K and no resizing of depth. Geometry per cell follows reference §2.2, written for any K and pose:

* depth d: `paper`: depth at the block-centre pixel; if invalid, the median of the valid pixels of the block; if
  none, the cell is invalid (not stored). `reference` (`depth24_from_first_row`): grid row r takes the depth of crop
  row 0 at crop column floor(r*S/n) for every column (POL:339); zeros are replaced by the max of the 24 samples.
* position: `d * K^-1 [u, v, 1]` in the camera, mapped by the memory pose (see `memory_pose`).
* region size s = d * (S/n) / fx (the metric width of one cell at planar depth d; d/12 at HFOV 90).
* theta: yaw of the viewing ray, counter-clockwise from world +Y (the reference's heading convention, so the learned
  sin/cos inputs see the same angles), in [0, 2pi). theta_rel = theta - camera heading (VLM patch input).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from runtime.errors import FrameError
from runtime.frames.frame import Frame
from runtime.profiles import CompatProfile

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class GridTransform:
    """Square centre crop of a HxW frame cut into an n x n grid (and resized to `model_size` for the networks)."""

    height: int
    width: int
    n: int = 24
    model_size: int = 336

    @property
    def side(self) -> int:
        return min(self.height, self.width)

    @property
    def x0(self) -> int:
        return (self.width - self.side) // 2

    @property
    def y0(self) -> int:
        return (self.height - self.side) // 2

    def cell_centres_px(self) -> tuple[np.ndarray, np.ndarray]:
        """(u, v) of the n*n cell centres in full-resolution pixel coordinates, row-major (CLIP token order)."""
        step = self.side / self.n
        centres = (np.arange(self.n) + 0.5) * step - 0.5
        u = np.tile(self.x0 + centres, self.n)
        v = np.repeat(self.y0 + centres, self.n)
        return u, v

    def cell_edges_px(self) -> np.ndarray:
        """Integer pixel offsets of the n+1 cell boundaries inside the crop (floor(i*S/n))."""
        return np.floor(np.arange(self.n + 1) * self.side / self.n).astype(np.int64)

    def crop(self, image: np.ndarray) -> np.ndarray:
        """The square centre crop of a full-resolution image (HxW or HxWxC)."""
        if image.shape[:2] != (self.height, self.width):
            size = (self.height, self.width)
            raise FrameError(f"image {image.shape[:2]} does not match the grid's frame size {size}")
        return image[self.y0 : self.y0 + self.side, self.x0 : self.x0 + self.side]

    def model_image(self, rgb: np.ndarray) -> np.ndarray:
        """The crop resized to model_size x model_size (bicubic, like torchvision's Resize in the reference)."""
        import cv2

        return cv2.resize(self.crop(rgb), (self.model_size, self.model_size), interpolation=cv2.INTER_CUBIC)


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

    def patch_pos_features(self) -> np.ndarray:
        """The VLM's 6-d patch input [x right, y forward, z up, sin theta_rel, cos theta_rel, s] (reference §7.2)."""
        p = self.points_cam
        return np.stack(
            [p[:, 0], p[:, 2], -p[:, 1], np.sin(self.theta_rel), np.cos(self.theta_rel), self.scale_m], axis=1
        ).astype(np.float32)


def memory_pose(frame: Frame, profile: CompatProfile, floor_z_m: float = 0.0) -> np.ndarray:
    """T_mem_cam: the camera pose the memory uses. `drop_camera_height` puts the camera at floor height (§2.1, §11.11).

    The floor height is `frame.extras["T_world_base"]`'s z where the loop provides the base pose, else `floor_z_m`.
    """
    if frame.T_world_cam is None:
        from runtime.errors import PoseError

        raise PoseError(f"{frame.source or 'frame'} #{frame.index}: no pose (T_world_cam is None); join poses first")
    T = np.array(frame.T_world_cam, dtype=np.float64)
    if profile.drop_camera_height:
        base = frame.extras.get("T_world_base")
        T[2, 3] = float(np.asarray(base)[2, 3]) if base is not None else floor_z_m
    return T


def heading_of(T_mem_cam: np.ndarray) -> float:
    """Camera heading in the reference convention: yaw of the optical axis, CCW from +Y."""
    fwd = T_mem_cam[:3, 2]
    return math.atan2(fwd[1], fwd[0]) - math.pi / 2.0


def grid_depth(depth_m: np.ndarray, grid: GridTransform, profile: CompatProfile) -> np.ndarray:
    """The n*n cell depths (row-major, 0 = invalid) following the profile (see module docstring)."""
    crop = grid.crop(depth_m)
    n = grid.n
    edges = grid.cell_edges_px()
    if profile.depth24_from_first_row:
        samples = crop[0, edges[:n]].astype(np.float32)  # one per grid row
        fill = samples.max() if samples.size else 0.0
        samples = np.where(samples > 0, samples, fill)
        return np.repeat(samples, n).astype(np.float32)
    centre = np.floor((np.arange(n) + 0.5) * grid.side / n).astype(np.int64)
    d = crop[centre[:, None], centre[None, :]].astype(np.float32).reshape(-1)
    for k in np.flatnonzero(d <= 0):
        r, c = divmod(int(k), n)
        block = crop[edges[r] : edges[r + 1], edges[c] : edges[c + 1]]
        good = block[block > 0]
        d[k] = float(np.median(good)) if good.size else 0.0
    return d


def cell_geometry(
    frame: Frame, T_mem_cam: np.ndarray, profile: CompatProfile, grid: GridTransform | None = None
) -> CellGeometry:
    """Back-project the grid cells of `frame` with its K into the memory frame (reference §2.2 for any camera)."""
    grid = grid or GridTransform(frame.height, frame.width)
    d = grid_depth(frame.depth_m, grid, profile)
    K = frame.K
    u, v = grid.cell_centres_px()
    xn = (u - K[0, 2]) / K[0, 0]
    yn = (v - K[1, 2]) / K[1, 1]
    rays = np.stack([xn, yn, np.ones_like(xn)], axis=1)
    valid = d > 0
    pc = rays * d[:, None]
    R = T_mem_cam[:3, :3]
    pm = pc @ R.T + T_mem_cam[:3, 3]
    dirs = rays @ R.T
    theta = np.mod(np.arctan2(dirs[:, 1], dirs[:, 0]) - math.pi / 2.0, TWO_PI)
    heading = heading_of(T_mem_cam)
    theta_rel = np.mod(theta - heading, TWO_PI)
    scale = d * (grid.side / grid.n) / K[0, 0]
    z = np.float32(0.0)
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
