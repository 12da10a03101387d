"""Decoding of MCAP messages into arrays, checked at the boundary: image sizes, finite poses, unit quaternions."""

from __future__ import annotations

import numpy as np

from runtime.errors import FrameError
from runtime.frames.checks import check_pose_tq
from runtime.geometry.transforms import tq_to_pose

_ENCODINGS = {"rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3), "16UC1": (np.uint16, 1), "mono16": (np.uint16, 1),
              "32FC1": (np.float32, 1), "mono8": (np.uint8, 1)}


def image_array(msg, where: str) -> np.ndarray:
    spec = _ENCODINGS.get(msg.encoding)
    if spec is None:
        raise FrameError(f"{where}: unsupported image encoding {msg.encoding!r}; use rgb8, 16UC1, mono16 or 32FC1")
    dtype, channels = spec
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    expected = msg.height * msg.width * channels * dt.itemsize
    if len(msg.data) != expected or msg.step * msg.height != expected:
        raise FrameError(
            f"{where}: {len(msg.data)} bytes for a {msg.width}x{msg.height} {msg.encoding} image "
            f"(expected {expected}); the recording is damaged"
        )
    arr = np.frombuffer(msg.data, dtype=dt).astype(dtype)
    shape = (msg.height, msg.width, channels) if channels > 1 else (msg.height, msg.width)
    arr = arr.reshape(shape)
    if msg.encoding == "bgr8":
        arr = arr[..., ::-1]
    return np.ascontiguousarray(arr)



def pose_tq(msg, where: str) -> tuple[np.ndarray, np.ndarray]:
    """(translation, quaternion xyzw) of a PoseStamped; `FrameError` when not finite or the quaternion is zero."""
    p, o = msg.pose.position, msg.pose.orientation
    t, q = np.array([p.x, p.y, p.z], dtype=np.float64), np.array([o.x, o.y, o.z, o.w], dtype=np.float64)
    check_pose_tq(t, q, where, FrameError)
    return t, q


def pose(msg, where: str) -> np.ndarray:
    """The 4x4 pose of a PoseStamped (checked like `pose_tq`)."""
    return tq_to_pose(*pose_tq(msg, where))
