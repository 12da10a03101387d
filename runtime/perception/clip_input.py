"""The CLIP input of a frame (crop geometry, 336x336 RGB crop, normalised pixel values), made once per frame.

It depends only on the frame's colour image, so a reader thread can make it while the loop is busy with the step
before (`prepare_clip_input`, run by `ReadAhead` and `BackgroundReader` at idle CPU priority). The step then takes it
from `frame.prepared` (`prepared_clip_input`) if it was made from this very `rgb` array, and makes it itself otherwise:
the result is the same either way, only where the time is spent differs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from runtime.frames.frame import Frame
from runtime.geometry.crop import CropGeometry
from runtime.perception.preprocess import clip_pixel_values, resize_and_crop

CROP = 336
GRID = 24
KEY = "clip_input"


@dataclass(frozen=True)
class ClipInput:
    """What CLIP, the segmenter and the vision tower read from one colour image."""

    geometry: CropGeometry
    crop: np.ndarray  # [336, 336, 3] uint8 RGB
    pixel_values: np.ndarray  # [1, 3, 336, 336] float32
    rgb: np.ndarray  # the colour image it was made from (a reference, not a copy)


def make_clip_input(rgb: np.ndarray) -> ClipInput:
    """Resize, centre-crop and normalise `rgb` (raises `FrameError` for a non-RGB image)."""
    geometry = CropGeometry.for_image(rgb.shape[1], rgb.shape[0], CROP, GRID)
    crop = resize_and_crop(rgb, geometry)
    return ClipInput(geometry, crop, clip_pixel_values(crop), rgb)


def prepare_clip_input(frame: Frame) -> Frame:
    """Attach the frame's CLIP input to `frame.prepared` (for reader threads); returns the same frame."""
    frame.prepared[KEY] = make_clip_input(frame.rgb)
    return frame


def prepared_clip_input(frame: Frame) -> ClipInput | None:
    """The CLIP input a reader thread attached to `frame`, or None when there is none for its current `rgb`."""
    made = frame.prepared.get(KEY)
    if not isinstance(made, ClipInput) or made.rgb is not frame.rgb:
        return None
    if (made.geometry.width, made.geometry.height) != (frame.width, frame.height):
        return None
    return made
