"""Decode the ROS 2 messages a bag holds into arrays, checking each against its own header fields.

Colour: `sensor_msgs/msg/Image` rgb8 / bgr8, or `CompressedImage` (JPEG/PNG, decoded with OpenCV). Depth: `Image`
16UC1 / mono16 (millimetres) or 32FC1 (metres, stored as millimetres so depth stays in one raw unit). An Image whose
`step`, `width`, `height` and data length disagree, or an encoding not listed here, is a `RecordingError` naming the
topic and the message index (0-based, in the bag's order on that topic).
"""

from __future__ import annotations

import struct

import numpy as np

from runtime.errors import PoseError, RecordingError
from runtime.frames.checks import check_intrinsics, check_pose_tq
from runtime.geometry.transforms import tq_to_pose

DEPTH_SCALE_M = 0.001  # every bag depth is read as uint16 millimetres
COLOUR_ENCODINGS = {"rgb8": 3, "bgr8": 3}
DEPTH_ENCODINGS = {"16UC1": (2, np.uint16), "mono16": (2, np.uint16), "32FC1": (4, np.float32)}


def header_stamp_ns(raw: bytes | memoryview) -> int:
    """The `header.stamp` of a CDR-serialised message whose first field is a std_msgs/Header, without decoding it."""
    if len(raw) < 12:
        raise ValueError("message shorter than a header")
    endian = "<" if raw[1] & 1 else ">"
    sec, nanosec = struct.unpack_from(endian + "iI", raw, 4)
    return sec * 1_000_000_000 + nanosec


def stamp_ns(msg: object) -> int:
    stamp = msg.header.stamp  # type: ignore[attr-defined]
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _pixels(msg, where: str, bytes_per_px: int) -> np.ndarray:
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if h <= 0 or w <= 0:
        raise RecordingError(f"{where}: image is {w}x{h}; width and height must be > 0")
    if step < w * bytes_per_px:
        raise RecordingError(f"{where}: step {step} is shorter than a row ({w} px x {bytes_per_px} B, {msg.encoding})"
                             "; the message is damaged or its encoding is wrong")
    if data.size != step * h:
        raise RecordingError(f"{where}: {data.size} data bytes, but step {step} x height {h} = {step * h}; the "
                             "message is damaged or was cut")
    return data.reshape(h, step)[:, : w * bytes_per_px]


def decode_colour(msg, msgtype: str, where: str) -> np.ndarray:
    """RGB uint8 HxWx3 of a colour Image or CompressedImage."""
    import cv2

    if msgtype.endswith("CompressedImage"):
        buf = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
        bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
        if bgr is None:
            raise RecordingError(f"{where}: CompressedImage ({msg.format!r}, {buf.size} B) could not be decoded; "
                                 "the message is damaged or not JPEG/PNG")
        return np.ascontiguousarray(bgr[:, :, ::-1])
    enc = str(msg.encoding)
    if enc not in COLOUR_ENCODINGS:
        raise RecordingError(f"{where}: colour encoding {enc!r} is not supported (give rgb8, bgr8 or a "
                             "CompressedImage); republish the camera in one of them")
    px = _pixels(msg, where, 3).reshape(int(msg.height), int(msg.width), 3)
    return np.ascontiguousarray(px[:, :, ::-1] if enc == "bgr8" else px)


def decode_depth(msg, where: str) -> np.ndarray:
    """uint16 millimetres (0 = invalid) of a depth Image."""
    enc = str(msg.encoding)
    if enc not in DEPTH_ENCODINGS:
        raise RecordingError(f"{where}: depth encoding {enc!r} is not supported (give 16UC1 in mm or 32FC1 in m)")
    size, dtype = DEPTH_ENCODINGS[enc]
    px = _pixels(msg, where, size)
    order = ">" if msg.is_bigendian else "<"
    values = np.ascontiguousarray(px).view(np.dtype(dtype).newbyteorder(order)).reshape(int(msg.height),
                                                                                        int(msg.width))
    if dtype == np.uint16:
        return values.astype(np.uint16, copy=False)
    mm = np.rint(np.nan_to_num(values.astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0) * 1000.0)
    return np.where((mm > 0) & (mm <= 65535), mm, 0).astype(np.uint16)


def camera_info(msg, where: str) -> tuple[np.ndarray, int, int, str, list[float]]:
    """(K, width, height, distortion model, coefficients) of a CameraInfo."""
    w, h = int(msg.width), int(msg.height)
    K = check_intrinsics(np.asarray(msg.k, dtype=np.float64), w, h, where, RecordingError)
    d = [float(x) for x in np.asarray(msg.d, dtype=np.float64).reshape(-1)]
    if not np.isfinite(d).all():
        raise RecordingError(f"{where}: distortion coefficients are not finite: {d}")
    return K, w, h, str(msg.distortion_model or "plumb_bob"), d


def transform_T(tf, where: str) -> np.ndarray:
    """4x4 of a geometry_msgs/Transform (translation + rotation quaternion); `PoseError` when not finite."""
    t = np.array([tf.translation.x, tf.translation.y, tf.translation.z], dtype=np.float64)
    q = np.array([tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w], dtype=np.float64)
    check_pose_tq(t, q, where, PoseError)
    return tq_to_pose(t, q)


def odometry_T(msg, where: str) -> np.ndarray:
    """4x4 T_odom_base of a nav_msgs/Odometry."""
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    t = np.array([p.x, p.y, p.z], dtype=np.float64)
    q = np.array([o.x, o.y, o.z, o.w], dtype=np.float64)
    check_pose_tq(t, q, where, PoseError)
    return tq_to_pose(t, q)
