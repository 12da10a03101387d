"""Model inputs made exactly as the models were trained (reference §1.2 step 3, §4.1, §7.2).

* CLIP (memory `memory_clip` and the LLaVA `vlm_vision` tower): shortest side to 336 with PIL bicubic (what OpenAI's
  `Resize(336)` and HF's CLIPImageProcessor do on PIL images), centre crop 336, `/255`, OpenAI CLIP mean/std, RGB,
  NCHW float32. Both towers use the same processor, so one tensor feeds both.
* FastSAM (YOLOv8-seg): the 336 crop letterboxed to S (uniform `cv2.INTER_LINEAR` scale, pad 114 centred, none at
  336 -> 576), `/255`, NCHW float32. Channel order: the `reference` profile feeds the channel-swapped image (the public
  code hands RGB numpy to Ultralytics, which takes numpy as BGR; §11 row 9), the `paper` profile feeds RGB.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from PIL import Image

from runtime.errors import FrameError
from runtime.geometry.crop import CropGeometry

CLIP_MEAN = np.array([0.48145466, 0.4578275, 0.40821073], dtype=np.float32)
CLIP_STD = np.array([0.26862954, 0.26130258, 0.27577711], dtype=np.float32)
LETTERBOX_PAD = 114
# the normalised value of each uint8 level per channel, computed with the same float32 operations as the per-pixel
# formula, so the lookup through OpenCV's LUT is bit-identical to it and much cheaper than the arithmetic per pixel
_CLIP_LUT = ((np.arange(256, dtype=np.float32) / np.float32(255.0))[None, :] - CLIP_MEAN[:, None]) / CLIP_STD[:, None]


def _check_rgb(rgb: np.ndarray) -> None:
    if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        got = f"{rgb.dtype} {rgb.shape}" if isinstance(rgb, np.ndarray) else type(rgb).__name__
        raise FrameError(f"perception needs an RGB uint8 HxWx3 image, got {got}")


def resize_and_crop(rgb: np.ndarray, geometry: CropGeometry | None = None, crop_size: int = 336) -> np.ndarray:
    """Shortest side to `crop_size` (PIL bicubic; skipped when already that size), then the centre square."""
    _check_rgb(rgb)
    h, w = rgb.shape[:2]
    g = geometry or CropGeometry.for_image(w, h, crop_size=crop_size, grid=1)
    if (g.width, g.height) != (w, h):
        raise FrameError(f"image is {w}x{h} but the crop geometry was made for {g.width}x{g.height}")
    rw, rh = g.resized_size
    left, top = g.offset_xy
    if (rw, rh) == (w, h):
        return np.ascontiguousarray(rgb[top : top + g.crop_size, left : left + g.crop_size])
    resized = Image.fromarray(rgb).resize((rw, rh), Image.BICUBIC)
    return np.array(resized.crop((left, top, left + g.crop_size, top + g.crop_size)))  # crop, then one copy out


def clip_pixel_values(crop_rgb: np.ndarray) -> np.ndarray:
    """[1, 3, S, S] float32 CLIP input from an already cropped RGB uint8 image: /255, mean/std, RGB channel order."""
    _check_rgb(crop_rgb)
    h, w = crop_rgb.shape[:2]
    out = np.empty((1, 3, h, w), dtype=np.float32)
    for c, plane in enumerate(cv2.split(crop_rgb)):  # planar uint8, then each plane through its float32 table
        cv2.LUT(plane, _CLIP_LUT[c].reshape(1, 256), dst=out[0, c])
    return out


@dataclass(frozen=True)
class Letterbox:
    """How an image was letterboxed into the S x S network input: scale `gain`, padding `pad_x`/`pad_y` (px)."""

    size: int
    gain: float
    pad_x: int
    pad_y: int
    src_width: int
    src_height: int


def letterbox(img: np.ndarray, size: int = 576) -> tuple[np.ndarray, Letterbox]:
    """Ultralytics LetterBox(auto=False): scale by min(S/h, S/w) with INTER_LINEAR, pad with 114 centred."""
    h, w = img.shape[:2]
    gain = min(size / h, size / w)
    new_w, new_h = int(round(w * gain)), int(round(h * gain))
    if (new_w, new_h) != (w, h):
        img = cv2.resize(img, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    dw, dh = (size - new_w) / 2, (size - new_h) / 2
    top, bottom = int(round(dh - 0.1)), int(round(dh + 0.1))
    left, right = int(round(dw - 0.1)), int(round(dw + 0.1))
    if top or bottom or left or right:
        img = cv2.copyMakeBorder(img, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(LETTERBOX_PAD,) * 3)
    return img, Letterbox(size, gain, left, top, w, h)


def fastsam_input(crop_rgb: np.ndarray, size: int = 576, bgr: bool = True) -> tuple[np.ndarray, Letterbox]:
    """[1, 3, S, S] float32 FastSAM input from the RGB crop; `bgr` (reference profile) swaps the channels first."""
    _check_rgb(crop_rgb)
    img = crop_rgb[..., ::-1] if bgr else crop_rgb
    boxed, lb = letterbox(np.ascontiguousarray(img), size)
    x = boxed.astype(np.float32) / np.float32(255.0)
    return np.ascontiguousarray(x.transpose(2, 0, 1)[None]), lb
