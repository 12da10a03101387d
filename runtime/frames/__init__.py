"""Frames: one posed RGB-D image (`Frame`), a recording's calibration, and the image utilities every source shares
(PNG I/O, depth units, depth-to-colour registration, boundary checks). Sources live in `runtime.sources`, pose
handling in `runtime.poses`."""

from runtime.errors import EndOfStream, FrameError, FrameTimeout
from runtime.frames.calibration import Calibration
from runtime.frames.frame import Frame

__all__ = ["Calibration", "EndOfStream", "Frame", "FrameError", "FrameTimeout"]
