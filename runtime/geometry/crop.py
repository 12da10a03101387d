"""Where each CLIP patch comes from: full-resolution pixel <-> 336x336 crop pixel <-> 24x24 cell.

Every model input is made the way CLIP's own pre-processing makes it (reference §1.2 step 3, §7.2): the image is
resized so its shorter side is `crop_size` (long side `int(crop_size * long / short)`, bicubic), then the centre
`crop_size` square is cut out (top/left offset `(resized - crop) // 2`). The ViT-L/14 grid splits that crop into
`grid x grid` cells of `crop_size / grid` pixels (24 cells of 14 px at 336); cell `(r, c)` is CLIP token `24 r + c`.

Coordinates: *continuous* pixel coordinates put pixel `i` on `[i, i + 1)` with its centre at `i + 0.5`, the
convention under which the resize is a pure scale. Intrinsics `K` use the OpenCV convention (pixel centre at the
integer), and `crop_K` / `grid_K` convert between the two. The memory uses `cell_pixels_full` to read depth for each
cell and `grid_K` to back-project cells; the segmenter and FastSAM paths use `cell_sample_crop`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from runtime.errors import ConfigError


@dataclass(frozen=True)
class CropGeometry:
    """The resize + centre-crop of one image size; build it with `CropGeometry.for_image(width, height)`."""

    width: int  # full-resolution image width (px)
    height: int
    crop_size: int = 336
    grid: int = 24

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise ConfigError(f"image size must be positive, got {self.width}x{self.height}")
        if self.crop_size < 1 or self.grid < 1 or self.crop_size % self.grid:
            raise ConfigError(
                f"crop_size {self.crop_size} must be a positive multiple of grid {self.grid} (336 and 24 for ViT-L/14)"
            )

    @classmethod
    def for_image(cls, width: int, height: int, crop_size: int = 336, grid: int = 24) -> CropGeometry:
        return cls(int(width), int(height), int(crop_size), int(grid))

    @property
    def resized_size(self) -> tuple[int, int]:
        """(width, height) after the shortest-side resize, as CLIP's Resize(crop_size) computes it (int truncation)."""
        w, h, s = self.width, self.height, self.crop_size
        if w <= h:
            return s, int(s * h / w)
        return int(s * w / h), s

    @property
    def scale_xy(self) -> tuple[float, float]:
        """Resized pixels per full-resolution pixel along x and y."""
        rw, rh = self.resized_size
        return rw / self.width, rh / self.height

    @property
    def offset_xy(self) -> tuple[int, int]:
        """(left, top) of the crop inside the resized image, in resized pixels."""
        rw, rh = self.resized_size
        return (rw - self.crop_size) // 2, (rh - self.crop_size) // 2

    @property
    def cell_px(self) -> int:
        """Crop pixels per grid cell side (14 for ViT-L/14 at 336)."""
        return self.crop_size // self.grid

    def full_to_crop(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Continuous full-resolution coordinates -> continuous crop coordinates (may fall outside the crop)."""
        sx, sy = self.scale_xy
        left, top = self.offset_xy
        return np.asarray(u, np.float64) * sx - left, np.asarray(v, np.float64) * sy - top

    def crop_to_full(self, uc: np.ndarray, vc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Continuous crop coordinates -> continuous full-resolution coordinates."""
        sx, sy = self.scale_xy
        left, top = self.offset_xy
        return (np.asarray(uc, np.float64) + left) / sx, (np.asarray(vc, np.float64) + top) / sy

    def crop_to_cell(self, uc: np.ndarray, vc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Continuous crop coordinates -> (row, col) of the cell; -1 where the point is outside the crop."""
        uc, vc = np.asarray(uc, np.float64), np.asarray(vc, np.float64)
        inside = (uc >= 0) & (uc < self.crop_size) & (vc >= 0) & (vc < self.crop_size)
        r = np.where(inside, np.floor(vc / self.cell_px), -1).astype(np.int64)
        c = np.where(inside, np.floor(uc / self.cell_px), -1).astype(np.int64)
        return r, c

    def full_pixel_to_cell(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Integer full-resolution pixel indices -> (row, col) of the cell holding the pixel centre, -1 if cropped."""
        uc, vc = self.full_to_crop(np.asarray(u) + 0.5, np.asarray(v) + 0.5)
        return self.crop_to_cell(uc, vc)

    def cell_centres_full(self) -> np.ndarray:
        """[grid, grid, 2] continuous full-resolution (u, v) of every cell centre."""
        k = (np.arange(self.grid) + 0.5) * self.cell_px
        uu, vv = np.meshgrid(k, k)
        u, v = self.crop_to_full(uu, vv)
        return np.stack([u, v], axis=-1)

    def cell_pixels_full(self) -> tuple[np.ndarray, np.ndarray]:
        """[grid, grid] integer full-resolution pixel (u, v) that contains each cell centre (to read depth per cell)."""
        centres = self.cell_centres_full()
        u = np.clip(np.floor(centres[..., 0]), 0, self.width - 1).astype(np.int64)
        v = np.clip(np.floor(centres[..., 1]), 0, self.height - 1).astype(np.int64)
        return u, v

    def cell_sample_crop(self) -> tuple[np.ndarray, np.ndarray]:
        """[grid, grid] integer crop pixel (u, v) = (cell_px c, cell_px r): what nearest down-sampling reads (§4.1)."""
        k = np.arange(self.grid) * self.cell_px
        uu, vv = np.meshgrid(k, k)
        return uu, vv

    def crop_K(self, K: np.ndarray) -> np.ndarray:
        """Intrinsics of the crop_size x crop_size crop from the full-resolution K (OpenCV pixel-centre convention)."""
        K = np.asarray(K, np.float64)
        sx, sy = self.scale_xy
        left, top = self.offset_xy
        out = np.eye(3)
        out[0, 0], out[1, 1] = K[0, 0] * sx, K[1, 1] * sy
        out[0, 1] = K[0, 1] * sx
        out[0, 2] = (K[0, 2] + 0.5) * sx - 0.5 - left
        out[1, 2] = (K[1, 2] + 0.5) * sy - 0.5 - top
        return out

    def grid_K(self, K: np.ndarray) -> np.ndarray:
        """Intrinsics of the grid x grid cell image (one pixel per cell), OpenCV convention: cell (r, c) at (c, r)."""
        Kc = self.crop_K(K)
        p = float(self.cell_px)
        out = np.eye(3)
        out[0, 0], out[1, 1], out[0, 1] = Kc[0, 0] / p, Kc[1, 1] / p, Kc[0, 1] / p
        out[0, 2] = (Kc[0, 2] + 0.5) / p - 0.5
        out[1, 2] = (Kc[1, 2] + 0.5) / p - 0.5
        return out
