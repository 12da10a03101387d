"""Shared pyrealsense2 helpers: a lazy import with a clear error, and profile intrinsics/extrinsics as numpy."""

from __future__ import annotations

import numpy as np

from runtime.errors import ConfigError


def import_rs():
    """pyrealsense2, imported only when a RealSense source is used, so the product imports without it."""
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        raise ConfigError(
            f"RealSense support needs pyrealsense2 ({exc}); install the extra with "
            "`pip install 'dynam3d-edge[realsense]'` and the Debian package libusb-1.0-0"
        ) from exc
    return rs


def intrinsics_K(intr) -> np.ndarray:
    """3x3 K of an `rs.intrinsics`."""
    return np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])


def extrinsics_T(extr) -> np.ndarray:
    """4x4 transform of an `rs.extrinsics` (librealsense stores the rotation column-major)."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(extr.rotation, dtype=np.float64).reshape(3, 3).T
    T[:3, 3] = np.asarray(extr.translation, dtype=np.float64)
    return T


def frame_array(rs, frame) -> tuple[str, np.ndarray]:
    """('depth' | 'color', a copy of the pixels as uint16 HxW or uint8 HxWx3 RGB) of an rs frame."""
    fmt = frame.profile.format()
    data = np.asanyarray(frame.get_data())
    if fmt == rs.format.z16:
        return "depth", data.copy()
    if fmt in (rs.format.rgb8, rs.format.bgr8):
        arr = data[..., ::-1] if fmt == rs.format.bgr8 else data
        return "color", np.array(arr, order="C", copy=True)  # a copy: holding rs buffers stalls the playback
    if fmt in (rs.format.rgba8, rs.format.bgra8):
        arr = data[..., 2::-1] if fmt == rs.format.bgra8 else data[..., :3]
        return "color", np.array(arr, order="C", copy=True)
    return str(fmt), data.copy()
