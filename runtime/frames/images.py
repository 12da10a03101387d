"""PNG read/write for colour (8-bit RGB) and depth/mask (16-bit) images, with errors that name the file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from runtime.errors import FrameError


def _open(path: Path) -> Image.Image:
    if not path.exists():
        raise FrameError(f"{path}: image file not found; the index (rgb.txt/depth.txt) names a file that is missing")
    try:
        im = Image.open(path)
        im.load()
    except (OSError, SyntaxError, UnidentifiedImageError, ValueError) as exc:
        raise FrameError(
            f"{path}: cannot decode the PNG ({exc}); the file is truncated or damaged: re-export the recording "
            "or delete this frame from the index"
        ) from exc
    return im


def read_rgb(path: Path) -> np.ndarray:
    """HxWx3 uint8 RGB of a colour PNG (grey or RGBA are converted)."""
    im = _open(Path(path))
    if im.mode != "RGB":
        im = im.convert("RGB")
    return np.asarray(im, dtype=np.uint8)


def read_u16(path: Path) -> np.ndarray:
    """HxW uint16 of a 16-bit PNG (depth in raw units, or instance ids); an 8-bit image is refused."""
    path = Path(path)
    im = _open(path)
    if im.mode not in ("I;16", "I;16B", "I;16L", "I"):
        raise FrameError(
            f"{path}: expected a 16-bit single-channel PNG, got mode {im.mode}; depth must be uint16 "
            "(TUM: 5000 units per metre), not 8-bit"
        )
    arr = np.asarray(im)
    if arr.dtype != np.uint16:
        if arr.min() < 0 or arr.max() > 65535:
            raise FrameError(f"{path}: values outside 0..65535")
        arr = arr.astype(np.uint16)
    return arr


def write_rgb(path: Path, rgb: np.ndarray, compress_level: int = 6) -> None:
    Image.fromarray(np.ascontiguousarray(rgb, dtype=np.uint8)).save(path, compress_level=compress_level)


def write_u16(path: Path, image: np.ndarray, compress_level: int = 6) -> None:
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint16)).save(path, compress_level=compress_level)
