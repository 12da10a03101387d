"""Which topics of a ROS 2 bag hold colour, depth, camera info and odometry: named by flags, else found by type.

Without a flag the usual names of the common drivers are tried in order (realsense-ros 4.x and 3.x, depthai-ros,
ZED, Orbbec), then any single topic of the right type whose name says what it is. A topic that cannot be found is a
`RecordingError` that lists the bag's topics with their types, so the user can pass the right flag.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from runtime.errors import ConfigError, RecordingError

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
INFO = "sensor_msgs/msg/CameraInfo"
ODOMETRY = "nav_msgs/msg/Odometry"
TF = "tf2_msgs/msg/TFMessage"

# driver defaults: realsense-ros 4.x (camera_namespace/camera_name = camera/camera), realsense-ros 3.x and Orbbec
# (/camera/...), depthai-ros (/oak/...), ZED (/zed/zed_node/...)
RGB_NAMES = (
    "/camera/camera/color/image_raw", "/camera/color/image_raw", "/oak/rgb/image_raw",
    "/zed/zed_node/rgb/image_rect_color", "/zed2/zed_node/rgb/image_rect_color",
)
DEPTH_NAMES = (
    "/camera/camera/aligned_depth_to_color/image_raw", "/camera/aligned_depth_to_color/image_raw",
    "/zed/zed_node/depth/depth_registered", "/zed2/zed_node/depth/depth_registered",
    "/camera/camera/depth/image_rect_raw", "/camera/depth/image_rect_raw", "/camera/depth/image_raw",
    "/oak/stereo/image_raw",
)
ODOM_NAMES = ("/odom", "/odometry/filtered", "/diff_drive_controller/odom", "/wheel/odometry")
DEFAULT_MAX_PAIR_DT_S = 0.02  # colour and depth closer than this pair (ApproximateTime-style); 30 fps is 33 ms apart


@dataclass(frozen=True)
class BagOptions:
    """What the command line says about a ROS 2 bag; every field None is found from the bag (topics, frames)."""

    rgb_topic: str | None = None
    depth_topic: str | None = None
    info_topic: str | None = None
    odom_topic: str | None = None
    camera_frame: str | None = None
    base_frame: str | None = None
    max_pair_dt_s: float = DEFAULT_MAX_PAIR_DT_S
    T_base_cam: np.ndarray | None = None  # the robot file's mount, for odometry-only bags

    def __post_init__(self) -> None:
        if not self.max_pair_dt_s > 0:
            raise ConfigError(f"--max-pair-dt-s must be > 0, got {self.max_pair_dt_s}")
        for flag, topic in (("--rgb-topic", self.rgb_topic), ("--depth-topic", self.depth_topic),
                            ("--info-topic", self.info_topic), ("--odom-topic", self.odom_topic)):
            if topic is not None and not topic.startswith("/"):
                raise ConfigError(f"{flag} {topic!r}: a ROS topic name starts with '/', e.g. /camera/camera/color/"
                                  "image_raw")


@dataclass(frozen=True)
class BagTopics:
    """The topics chosen: depth_info is None when depth is aligned to colour (no second CameraInfo needed)."""

    rgb: str
    rgb_type: str
    depth: str
    info: str
    depth_info: str | None
    odom: str | None


def topic_list(types: dict[str, str]) -> str:
    return "; ".join(f"{t} ({types[t]})" for t in sorted(types)) or "none"


def _missing(path: object, what: str, flag: str, types: dict[str, str]) -> RecordingError:
    return RecordingError(f"{path}: no {what} topic found; name it with {flag}. The bag's topics: {topic_list(types)}")


def _pick(types: dict[str, str], given: str | None, names: tuple[str, ...], kinds: tuple[str, ...], words: tuple,
          path: object, what: str, flag: str) -> str:
    if given is not None:
        if given not in types:
            raise RecordingError(f"{path}: {flag} {given}: no such topic. The bag's topics: {topic_list(types)}")
        if types[given] not in kinds:
            raise RecordingError(f"{path}: {flag} {given} is a {types[given]}, not {' or '.join(kinds)}")
        return given
    for name in names:
        for candidate in (name, name + "/compressed"):
            if types.get(candidate) in kinds:
                return candidate
    found = [t for t, k in types.items() if k in kinds and any(w in t.lower() for w in words)]
    if len(found) == 1:
        return found[0]
    if len(found) > 1:
        raise RecordingError(f"{path}: several {what} topics ({', '.join(sorted(found))}); choose one with {flag}")
    raise _missing(path, what, flag, types)


def info_beside(image_topic: str) -> str:
    """The CameraInfo a driver publishes beside an image: /ns/image_raw[/compressed] -> /ns/camera_info."""
    parts = image_topic.split("/")
    if parts[-1] in ("compressed", "compressedDepth"):
        parts = parts[:-1]
    return "/".join(parts[:-1] + ["camera_info"])


def find_topics(types: dict[str, str], options: BagOptions, path: object) -> BagTopics:
    """Choose the bag's topics (`types`: topic -> message type) as `options` and the driver defaults say."""
    rgb = _pick(types, options.rgb_topic, RGB_NAMES, (IMAGE, COMPRESSED), ("color", "colour", "rgb"), path,
                "colour image", "--rgb-topic")
    depth = _pick(types, options.depth_topic, DEPTH_NAMES, (IMAGE,), ("depth",), path, "depth image",
                  "--depth-topic")
    info = options.info_topic or info_beside(rgb)
    if types.get(info) != INFO:
        raise RecordingError(f"{path}: no sensor_msgs/msg/CameraInfo at {info} for the colour intrinsics; name it "
                             f"with --info-topic. The bag's topics: {topic_list(types)}")
    depth_info = info_beside(depth)
    odom = options.odom_topic
    if odom is not None and types.get(odom) != ODOMETRY:
        raise RecordingError(f"{path}: --odom-topic {odom}: no nav_msgs/msg/Odometry topic of that name. The bag's "
                             f"topics: {topic_list(types)}")
    if odom is None:
        odom = next((t for t in ODOM_NAMES if types.get(t) == ODOMETRY), None)
        if odom is None:
            odoms = [t for t, k in types.items() if k == ODOMETRY]
            odom = odoms[0] if len(odoms) == 1 else None
    return BagTopics(rgb, types[rgb], depth, info, depth_info if types.get(depth_info) == INFO else None, odom)
