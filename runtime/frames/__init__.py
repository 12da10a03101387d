"""Frames and the sources that produce them (live RealSense, RealSense files, TUM folders, MCAP recordings, sim)."""

from runtime.errors import EndOfStream, FrameError, FrameTimeout
from runtime.frames.frame import Frame
from runtime.frames.source import FrameSource

__all__ = ["EndOfStream", "Frame", "FrameError", "FrameSource", "FrameTimeout"]
