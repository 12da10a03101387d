"""Frames and the sources that produce them (live RealSense, RealSense files, TUM folders, MCAP recordings, sim).

pyrealsense2 is imported only when a RealSense source is opened, so this package imports without it.
"""

from runtime.errors import EndOfStream, FrameError, FrameTimeout
from runtime.frames.calibration import Calibration
from runtime.frames.frame import Frame
from runtime.frames.mcap_recording import McapRecording, McapWriter
from runtime.frames.open import open_recording, open_source
from runtime.frames.poses import PoseJoin, PoseSource
from runtime.frames.realsense_camera import RealSenseCamera
from runtime.frames.realsense_file import RealSenseFile
from runtime.frames.source import FrameSource
from runtime.frames.tum import TumFolder, TumWriter

__all__ = [
    "Calibration", "EndOfStream", "Frame", "FrameError", "FrameSource", "FrameTimeout", "McapRecording", "McapWriter",
    "PoseJoin", "PoseSource", "RealSenseCamera", "RealSenseFile", "TumFolder", "TumWriter", "open_recording",
    "open_source",
]
