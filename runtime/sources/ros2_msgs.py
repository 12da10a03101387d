"""ROS 2 message schemas (ros2msg text) and a small CDR encoder for the messages a recording writes.

mcap-ros2-support decodes these; its generic encoder writes byte arrays one element at a time (about a second per
640x480 image), so images are encoded here with `struct` and one bulk copy.
"""

from __future__ import annotations

import struct

import numpy as np

_SEP = "\n" + "=" * 80 + "\n"

HEADER = "builtin_interfaces/Time stamp\nstring frame_id"
IMAGE = (
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\n"
    "uint8[] data" + _SEP + "MSG: std_msgs/Header\n" + HEADER
)
CAMERA_INFO = (
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\nfloat64[9] k\n"
    "float64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\nsensor_msgs/RegionOfInterest roi"
    + _SEP + "MSG: std_msgs/Header\n" + HEADER
    + _SEP + "MSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\n"
    "bool do_rectify"
)
POSE_STAMPED = (
    "std_msgs/Header header\ngeometry_msgs/Pose pose"
    + _SEP + "MSG: std_msgs/Header\n" + HEADER
    + _SEP + "MSG: geometry_msgs/Pose\ngeometry_msgs/Point position\ngeometry_msgs/Quaternion orientation"
    + _SEP + "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z"
    + _SEP + "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w"
)

SCHEMAS = {
    "sensor_msgs/msg/Image": IMAGE,
    "sensor_msgs/msg/CameraInfo": CAMERA_INFO,
    "geometry_msgs/msg/PoseStamped": POSE_STAMPED,
}


class _Cdr:
    """Little-endian CDR with the 4-byte encapsulation header; alignment is relative to the end of that header."""

    def __init__(self) -> None:
        self.parts: list[bytes] = [b"\x00\x01\x00\x00"]
        self.size = 0

    def _align(self, n: int) -> None:
        pad = (-self.size) % n
        if pad:
            self.parts.append(b"\x00" * pad)
            self.size += pad

    def raw(self, data: bytes, align: int = 1) -> None:
        self._align(align)
        self.parts.append(data)
        self.size += len(data)

    def u32(self, v: int) -> None:
        self.raw(struct.pack("<I", v), 4)

    def i32(self, v: int) -> None:
        self.raw(struct.pack("<i", v), 4)

    def u8(self, v: int) -> None:
        self.raw(struct.pack("<B", v))

    def f64s(self, values) -> None:
        self.raw(struct.pack(f"<{len(values)}d", *values), 8)

    def string(self, s: str) -> None:
        b = s.encode() + b"\x00"
        self.u32(len(b))
        self.raw(b)

    def header(self, stamp_ns: int, frame_id: str) -> None:
        self.i32(stamp_ns // 1_000_000_000)
        self.u32(stamp_ns % 1_000_000_000)
        self.string(frame_id)

    def bytes(self) -> bytes:
        return b"".join(self.parts)


def encode_image(stamp_ns: int, frame_id: str, image: np.ndarray, encoding: str) -> bytes:
    """sensor_msgs/Image of an HxW or HxWxC array (rgb8, 16UC1, mono16, 32FC1), little-endian."""
    image = np.ascontiguousarray(image)
    if image.dtype.byteorder == ">":
        image = image.astype(image.dtype.newbyteorder("<"))
    h, w = image.shape[:2]
    w_ = _Cdr()
    w_.header(stamp_ns, frame_id)
    w_.u32(h)
    w_.u32(w)
    w_.string(encoding)
    w_.u8(0)
    w_.u32(image.nbytes // h if h else 0)
    w_.u32(image.nbytes)
    w_.raw(image.tobytes())
    return w_.bytes()


def encode_camera_info(
    stamp_ns: int, frame_id: str, width: int, height: int, K: np.ndarray, distortion_model: str, d: list[float]
) -> bytes:
    """sensor_msgs/CameraInfo of a pinhole camera (R = I, P = [K | 0])."""
    K = np.asarray(K, dtype=np.float64)
    P = np.zeros((3, 4))
    P[:, :3] = K
    w_ = _Cdr()
    w_.header(stamp_ns, frame_id)
    w_.u32(height)
    w_.u32(width)
    w_.string(distortion_model)
    w_.u32(len(d))
    if d:
        w_.f64s([float(x) for x in d])
    w_.f64s(K.ravel().tolist())
    w_.f64s(np.eye(3).ravel().tolist())
    w_.f64s(P.ravel().tolist())
    for v in (0, 0, 0, 0, 0, 0):  # binning x/y, roi offsets and size
        w_.u32(v)
    w_.u8(0)
    return w_.bytes()


def encode_pose_stamped(stamp_ns: int, frame_id: str, t: np.ndarray, q: np.ndarray) -> bytes:
    """geometry_msgs/PoseStamped from translation (3,) and quaternion (x, y, z, w)."""
    w_ = _Cdr()
    w_.header(stamp_ns, frame_id)
    w_.f64s([float(v) for v in t] + [float(v) for v in q])
    return w_.bytes()
