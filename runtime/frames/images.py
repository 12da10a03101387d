"""PNG read/write for colour (8-bit RGB) and depth/mask (16-bit) images, with errors that name the file."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from runtime.errors import FrameError


def _decode(path: Path, flags: int) -> np.ndarray:
    """The decoded PNG. OpenCV decodes with the GIL released, so a read-ahead thread never stalls the loop's thread
    (PIL holds it for the whole inflate, which stalls the loop at the start of every step)."""
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except FileNotFoundError:
        raise FrameError(f"{path}: image file not found; the index (rgb.txt/depth.txt) names a file that is missing: "
                         f"restore the file or remove its line from the index"
                         ) from None
    except OSError as exc:
        raise FrameError(f"{path}: cannot read the image file ({exc}); check its permissions and the disk") from exc
    img = cv2.imdecode(data, flags) if data.size else None
    if img is None:
        raise FrameError(
            f"{path}: cannot decode the PNG ({data.size} bytes: not an image, or truncated); the file is truncated or "
            "damaged: re-export the recording or delete this frame from the index"
        )
    return img


def read_rgb(path: Path) -> np.ndarray:
    """HxWx3 uint8 RGB of a colour PNG (grey, palette or RGBA are converted)."""
    return cv2.cvtColor(_decode(Path(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def read_u16(path: Path) -> np.ndarray:
    """HxW uint16 of a 16-bit PNG (depth in raw units, or instance ids); an 8-bit image is refused."""
    path = Path(path)
    arr = _decode(path, cv2.IMREAD_UNCHANGED)
    if arr.ndim != 2 or arr.dtype != np.uint16:
        kind = f"{arr.dtype} with {1 if arr.ndim == 2 else arr.shape[2]} channel(s)"
        raise FrameError(
            f"{path}: expected a 16-bit single-channel PNG, got {kind}; depth must be uint16 "
            "(TUM: 5000 units per metre), not 8-bit"
        )
    return arr


def write_rgb(path: Path, rgb: np.ndarray, compress_level: int = 6) -> None:
    Image.fromarray(np.ascontiguousarray(rgb, dtype=np.uint8)).save(path, compress_level=compress_level)


def write_u16(path: Path, image: np.ndarray, compress_level: int = 6) -> None:
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint16)).save(path, compress_level=compress_level)
