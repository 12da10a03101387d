"""ROS 2 bags written by `rosbags` from sim frames (known poses), laid out as the robot's drivers publish them.

Camera: realsense-ros 4.x (https://github.com/IntelRealSense/realsense-ros, README "Published Topics" and "TF from
coordinate A to coordinate B"): camera_namespace and camera_name both `camera`, so topics are
/camera/camera/color/image_raw (rgb8), /camera/camera/color/camera_info, /camera/camera/aligned_depth_to_color/
image_raw (16UC1, mm, frame camera_color_optical_frame), /camera/camera/depth/image_rect_raw (16UC1, frame
camera_depth_optical_frame) with /camera/camera/depth/camera_info; image_transport's compressed colour is
<topic>/compressed (CompressedImage, format "rgb8; jpeg compressed bgr8"). Frames: camera_link -> camera_color_frame
-> camera_color_optical_frame and camera_link -> camera_depth_frame -> camera_depth_optical_frame on /tf_static;
images and infos are published with the driver's default image_qos/info_qos (SYSTEM_DEFAULT: reliable, volatile,
keep last). base_link -> camera_link comes from robot_state_publisher (URDF) on /tf_static (tf2_ros
StaticTransformBroadcaster QoS: reliable, transient local, keep last 1).
Base: ros2_controllers' diff_drive_controller (docs "diff_drive_controller", parameters odom_frame_id `odom`,
base_frame_id `base_link`, enable_odom_tf true): nav_msgs/Odometry on /odom (controller's ~/odom remapped) and
odom -> base_link on /tf (tf2_ros TransformBroadcaster QoS: reliable, volatile, keep last 100).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from runtime.frames.align import align_depth_to_color
from runtime.frames.depth_units import depth_m_to_raw
from runtime.geometry.transforms import interpolate_pose, pose_to_tq

NS = "/camera/camera"
COLOUR_FRAME, DEPTH_FRAME = "camera_color_optical_frame", "camera_depth_optical_frame"
T_LINK_COLOUR = np.array([[1.0, 0, 0, 0], [0, 1, 0, 0.015], [0, 0, 1, 0], [0, 0, 0, 1]])  # camera_link -> colour
T_FRAME_OPTICAL = np.array([[0.0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]])  # x fwd -> z fwd
STAMP_OFFSET_S = 1000.0


def _qos(depth: int, transient: bool = False):
    from rosbags.rosbag2.metadata import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    never = QosTime(sec=0, nsec=0)
    return Qos(QosHistory.KEEP_LAST, depth, QosReliability.RELIABLE,
               QosDurability.TRANSIENT_LOCAL if transient else QosDurability.VOLATILE, never, never,
               QosLiveliness.AUTOMATIC, never, False)


class BagWriter:
    """Typed messages into a rosbag2 folder (MCAP or sqlite3 storage) through rosbags' writer and typestore."""

    def __init__(self, path: Path, storage: str = "mcap") -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        self.ts = get_typestore(Stores.ROS2_HUMBLE)
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        self._w = Writer(path, version=8, storage_plugin=plugin)
        self._w.open()
        self._conns: dict[str, object] = {}

    def t(self, name: str):
        return self.ts.types[name]

    def header(self, ns: int, frame_id: str):
        Time, Header = self.t("builtin_interfaces/msg/Time"), self.t("std_msgs/msg/Header")
        return Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=frame_id)

    def put(self, topic: str, msg, ns: int, qos=None) -> None:
        conn = self._conns.get(topic)
        if conn is None:
            conn = self._conns[topic] = self._w.add_connection(
                topic, msg.__msgtype__, typestore=self.ts, offered_qos_profiles=[qos or _qos(10)])
        self._w.write(conn, ns, self.ts.serialize_cdr(msg, msg.__msgtype__))

    def close(self) -> None:
        self._w.close()

    # message builders
    def image(self, ns: int, frame_id: str, array: np.ndarray, encoding: str):
        a = np.ascontiguousarray(array)
        h, w = a.shape[:2]
        return self.t("sensor_msgs/msg/Image")(header=self.header(ns, frame_id), height=h, width=w, encoding=encoding,
                                               is_bigendian=0, step=a.nbytes // h,
                                               data=a.reshape(-1).view(np.uint8))

    def compressed(self, ns: int, frame_id: str, rgb: np.ndarray):
        import cv2

        ok, buf = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
        return self.t("sensor_msgs/msg/CompressedImage")(header=self.header(ns, frame_id),
                                                         format="rgb8; jpeg compressed bgr8", data=buf.reshape(-1))

    def info(self, ns: int, frame_id: str, K: np.ndarray, w: int, h: int):
        P = np.zeros(12)
        P[[0, 1, 2, 4, 5, 6, 10]] = [K[0, 0], 0, K[0, 2], K[1, 1], K[1, 2], 0, 1]
        RoI = self.t("sensor_msgs/msg/RegionOfInterest")
        return self.t("sensor_msgs/msg/CameraInfo")(
            header=self.header(ns, frame_id), height=h, width=w, distortion_model="plumb_bob", d=np.zeros(5),
            k=np.asarray(K, np.float64).reshape(-1), r=np.eye(3).reshape(-1), p=P, binning_x=0, binning_y=0,
            roi=RoI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))

    def tf(self, ns: int, edges: list[tuple[str, str, np.ndarray]]):
        V3, Q = self.t("geometry_msgs/msg/Vector3"), self.t("geometry_msgs/msg/Quaternion")
        TfS, Tf = self.t("geometry_msgs/msg/TransformStamped"), self.t("geometry_msgs/msg/Transform")
        out = []
        for parent, child, T in edges:
            t, q = pose_to_tq(T) if np.isfinite(T).all() else (T[:3, 3], np.full(4, np.nan))
            out.append(TfS(header=self.header(ns, parent), child_frame_id=child, transform=Tf(
                translation=V3(x=t[0], y=t[1], z=t[2]), rotation=Q(x=q[0], y=q[1], z=q[2], w=q[3]))))
        return self.t("tf2_msgs/msg/TFMessage")(transforms=out)

    def odometry(self, ns: int, T: np.ndarray):
        t, q = pose_to_tq(T)
        P, Pt, Q = self.t("geometry_msgs/msg/Pose"), self.t("geometry_msgs/msg/Point"), \
            self.t("geometry_msgs/msg/Quaternion")
        PwC, TwC = self.t("geometry_msgs/msg/PoseWithCovariance"), self.t("geometry_msgs/msg/TwistWithCovariance")
        Tw, V3 = self.t("geometry_msgs/msg/Twist"), self.t("geometry_msgs/msg/Vector3")
        zero = V3(x=0.0, y=0.0, z=0.0)
        return self.t("nav_msgs/msg/Odometry")(
            header=self.header(ns, "odom"), child_frame_id="base_link",
            pose=PwC(pose=P(position=Pt(x=t[0], y=t[1], z=t[2]), orientation=Q(x=q[0], y=q[1], z=q[2], w=q[3])),
                     covariance=np.zeros(36)),
            twist=TwC(twist=Tw(linear=zero, angular=zero), covariance=np.zeros(36)))


def shifted(frames: list) -> list:
    """The sim's frames with stamps moved off zero (a bag's stamps are wall-clock)."""
    for f in frames:
        f.stamp_s = f.stamp_s + STAMP_OFFSET_S
    return frames


def write_static_and_odom(w: BagWriter, frames: list, T_base_cam: np.ndarray, kind: str = "aligned",
                          pose_from: int = 0) -> None:
    """The camera mount on /tf_static and the base on /tf (or /odom for kind odometry), from frame `pose_from` on,
    at each frame stamp and half-way between frames (so the join interpolates)."""
    T_base_link = T_base_cam @ np.linalg.inv(T_LINK_COLOUR @ T_FRAME_OPTICAL)
    first_ns = int(round(frames[0].stamp_s * 1e9))
    if kind != "odometry":
        static = [("camera_link", "camera_color_frame", T_LINK_COLOUR),
                  ("camera_color_frame", COLOUR_FRAME, T_FRAME_OPTICAL),
                  ("camera_link", "camera_depth_frame", np.eye(4)),
                  ("camera_depth_frame", DEPTH_FRAME, T_FRAME_OPTICAL)]
        if kind != "broken_tf":
            static.insert(0, ("base_link", "camera_link", T_base_link))
        w.put("/tf_static", w.tf(first_ns, static), first_ns, _qos(1, transient=True))
    for i in range(pose_from, len(frames)):
        f = frames[i]
        ns = int(round(f.stamp_s * 1e9))
        odom = [(ns, f.T_world_base)]
        if i + 1 < len(frames):
            mid = (ns + int(round(frames[i + 1].stamp_s * 1e9))) // 2
            odom.append((mid, interpolate_pose(f.T_world_base, frames[i + 1].T_world_base, 0.5)))
        for ons, T in odom:
            if kind == "nan_tf" and i == 1 and ons == ns:
                T = np.full((4, 4), np.nan)
            if kind == "odometry":
                w.put("/odom", w.odometry(ons, T), ons)
            else:
                w.put("/tf", w.tf(ons, [("odom", "base_link", T)]), ons, _qos(100))


def write_bag(path: Path, frames: list, T_base_cam: np.ndarray, kind: str = "aligned", storage: str = "mcap",
              depth_shift_ns: int = 0, pose_from: int = 0) -> Path:
    """kind: aligned | unaligned (CompressedImage colour, depth in its own frame) | odometry (no tf) | broken_tf
    (tf_static lacks base_link -> camera_link) | nan_tf (a non-finite odom -> base_link)."""
    w = BagWriter(path, storage)
    T_colour_depth = np.linalg.inv(T_LINK_COLOUR @ T_FRAME_OPTICAL) @ T_FRAME_OPTICAL  # depth optical in colour's
    write_static_and_odom(w, frames, T_base_cam, kind, pose_from)
    for f in frames:
        ns = int(round(f.stamp_s * 1e9))
        raw = depth_m_to_raw(f.depth_m, 0.001)
        h, wd = raw.shape
        w.put(f"{NS}/color/camera_info", w.info(ns, COLOUR_FRAME, f.K, wd, h), ns)
        dns = ns + depth_shift_ns
        if kind == "unaligned":
            w.put(f"{NS}/color/image_raw/compressed", w.compressed(ns, COLOUR_FRAME, f.rgb), ns)
            d_raw = align_depth_to_color(raw, f.K, f.K, (wd, h), np.linalg.inv(T_colour_depth), 0.001)
            w.put(f"{NS}/depth/camera_info", w.info(dns, DEPTH_FRAME, f.K, wd, h), dns)
            w.put(f"{NS}/depth/image_rect_raw", w.image(dns, DEPTH_FRAME, d_raw, "16UC1"), dns)
        else:
            w.put(f"{NS}/color/image_raw", w.image(ns, COLOUR_FRAME, f.rgb, "rgb8"), ns)
            w.put(f"{NS}/aligned_depth_to_color/image_raw", w.image(dns, COLOUR_FRAME, raw, "16UC1"), dns)
    w.close()
    return path
