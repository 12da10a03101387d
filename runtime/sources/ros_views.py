"""What a run's recording shows ROS tools (ros2 bag play, Foxglove, RViz) without our code.

Beside the frames (`McapWriter`): `/tf_static` base_link -> camera_color_optical_frame (the mount, once), `/tf`
odom -> base_link per step (REP 105; the recording's world is the odometry frame), the memory every
`memory_every_steps` steps as `sensor_msgs/msg/PointCloud2` (x, y, z, rgb by instance, instance id) on
/dynam3d/memory/points and `visualization_msgs/msg/MarkerArray` (a box per instance, a cube list of the zones) on
/dynam3d/memory/markers, and each decided action as `std_msgs/msg/String` on /dynam3d/action.

Messages are built and CDR-encoded with the rosbags typestore (ROS 2 Humble definitions), whose ros2msg text is the
MCAP schema, so what ROS tools decode is what rosbags defines. The memory cloud is the costly part (one copy of the
live points, and a Python object per marker: tens of ms at 1e5 points), hence the low rate; tf and the action are a
few hundred bytes a step. With `background=True` (the loop's) the control thread only takes the memory's arrays (the
next update cannot change them) and a writer thread builds, encodes and writes the cloud and markers, as the viewer
does (`VizWorker`: a bounded queue, a snapshot dropped and counted when it falls behind); `close()` drains it.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np

from runtime.geometry.transforms import pose_to_tq
from runtime.poses.stamps import to_ns

TF_STATIC_TOPIC, TF_TOPIC = "/tf_static", "/tf"
CLOUD_TOPIC, MARKERS_TOPIC, ACTION_TOPIC = "/dynam3d/memory/points", "/dynam3d/memory/markers", "/dynam3d/action"
ODOM_FRAME, BASE_FRAME, CAMERA_FRAME = "odom", "base_link", "camera_color_optical_frame"
FLOAT32, INT32 = 7, 5  # sensor_msgs/PointField datatypes
CUBE, CUBE_LIST, DELETEALL = 1, 6, 3  # visualization_msgs/Marker type and action


@lru_cache(maxsize=1)
def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


class RosViews:
    """Writes the ROS views of each step into a `McapWriter` (its `write_cdr`)."""

    def __init__(self, writer: Any, memory_every_steps: int = 10, background: bool = False) -> None:
        if memory_every_steps < 1:
            raise ValueError(f"memory_every_steps must be >= 1, got {memory_every_steps}")
        self.writer = writer
        self.memory_every_steps = memory_every_steps
        self.ts = _typestore()
        self._static_written = False
        self.worker = None
        if background:
            from runtime.loop.viz_worker import VizWorker

            self.worker = VizWorker(self._write_arrays, capacity=2, name="ros-views")

    def close(self, timeout_s: float = 30.0) -> None:
        """Write what the thread has queued (background mode), then stop it."""
        if self.worker is not None:
            self.worker.close(timeout_s)

    def _put(self, topic: str, msg: Any, ns: int) -> None:
        name = msg.__msgtype__
        self.writer.write_cdr(topic, name, self.ts.generate_msgdef(name)[0], ns,
                              bytes(self.ts.serialize_cdr(msg, name)))

    def _t(self, name: str):
        return self.ts.types[name]

    def _header(self, ns: int, frame_id: str):
        return self._t("std_msgs/msg/Header")(stamp=self._t("builtin_interfaces/msg/Time")(
            sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=frame_id)

    def _tf(self, ns: int, parent: str, child: str, T: np.ndarray):
        t, q = pose_to_tq(T)
        V3, Q = self._t("geometry_msgs/msg/Vector3"), self._t("geometry_msgs/msg/Quaternion")
        ts = self._t("geometry_msgs/msg/TransformStamped")(
            header=self._header(ns, parent), child_frame_id=child, transform=self._t("geometry_msgs/msg/Transform")(
                translation=V3(x=t[0], y=t[1], z=t[2]), rotation=Q(x=q[0], y=q[1], z=q[2], w=q[3])))
        return self._t("tf2_msgs/msg/TFMessage")(transforms=[ts])

    def step(self, index: int, frame: Any, memory: Any, action_text: str) -> None:
        """tf and the action every step; the memory on step 0 and every `memory_every_steps` after."""
        ns = to_ns(frame.stamp_s)
        T_base_cam = getattr(self.writer, "T_base_cam", None)
        if not self._static_written and T_base_cam is not None:
            self._put(TF_STATIC_TOPIC, self._tf(ns, BASE_FRAME, CAMERA_FRAME, T_base_cam), ns)
            self._static_written = True
        if frame.T_world_base is not None:
            self._put(TF_TOPIC, self._tf(ns, ODOM_FRAME, BASE_FRAME, frame.T_world_base), ns)
        elif frame.T_world_cam is not None:  # no base pose known: place the camera itself
            self._put(TF_TOPIC, self._tf(ns, ODOM_FRAME, CAMERA_FRAME, frame.T_world_cam), ns)
        self._put(ACTION_TOPIC, self._t("std_msgs/msg/String")(data=str(action_text)), ns)
        if index % self.memory_every_steps == 0 and hasattr(memory, "points_world") and hasattr(memory, "store"):
            self.write_memory(ns, memory)

    def write_memory(self, ns: int, memory: Any) -> None:
        from runtime.loop.viz import _memory_arrays

        arrays = _memory_arrays(memory)  # on the caller's thread: the next update replaces, never writes, these
        if self.worker is not None:
            self.worker.submit((ns, arrays))
        else:
            self._write_arrays((ns, arrays))

    def _write_arrays(self, item: tuple[int, tuple]) -> None:
        from runtime.loop.viz_draw import make_view

        ns, arrays = item
        view = make_view(*arrays)
        self._put(CLOUD_TOPIC, self.cloud(ns, view.points, view.colours_rgb, view.instance_ids), ns)
        self._put(MARKERS_TOPIC, self.markers(ns, view), ns)

    def cloud(self, ns: int, points: np.ndarray, colours_rgb: np.ndarray, ids: np.ndarray):
        """PointCloud2 of N points: float32 x y z, rgb packed in a float32 (RViz, Foxglove), int32 instance."""
        n = len(points)
        rec = np.zeros(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4"), ("instance", "<i4")])
        p = np.asarray(points, np.float32).reshape(-1, 3)
        rec["x"], rec["y"], rec["z"] = p[:, 0], p[:, 1], p[:, 2]
        c = np.asarray(colours_rgb, np.uint32).reshape(-1, 3)
        rec["rgb"] = (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]
        rec["instance"] = np.asarray(ids, np.int64).clip(-1, 2**31 - 1)
        PF = self._t("sensor_msgs/msg/PointField")
        fields = [PF(name=k, offset=o, datatype=d, count=1) for k, o, d in
                  (("x", 0, FLOAT32), ("y", 4, FLOAT32), ("z", 8, FLOAT32), ("rgb", 12, FLOAT32),
                   ("instance", 16, INT32))]
        return self._t("sensor_msgs/msg/PointCloud2")(
            header=self._header(ns, ODOM_FRAME), height=1, width=n, fields=fields, is_bigendian=False,
            point_step=rec.itemsize, row_step=rec.itemsize * n, data=rec.view(np.uint8).reshape(-1),
            is_dense=True)

    def markers(self, ns: int, view: Any):
        """A box around each instance's points (its colour) and one cube list of the zone cells, after a DELETEALL."""
        Marker = self._t("visualization_msgs/msg/Marker")
        out = [self._marker(Marker, ns, "all", 0, DELETEALL, np.zeros(3), np.ones(3), (0, 0, 0))]
        ids = np.asarray(view.instance_ids)
        rows = np.flatnonzero(ids >= 0)
        rows = rows[np.argsort(ids[rows], kind="stable")]  # one sort, then each instance is a run of rows
        if rows.size:
            sorted_ids = ids[rows]
            starts = np.flatnonzero(np.r_[True, sorted_ids[1:] != sorted_ids[:-1]])
            pts = np.asarray(view.points, np.float32)[rows]
            los, his = np.minimum.reduceat(pts, starts), np.maximum.reduceat(pts, starts)
            for iid, first, lo, hi in zip(sorted_ids[starts], rows[starts], los, his, strict=True):
                colour = tuple(int(x) for x in view.colours_rgb[first])
                out.append(self._marker(Marker, ns, "instances", int(iid), CUBE, (lo + hi) / 2,
                                        np.maximum(hi - lo, 0.02), colour, alpha=0.4))
        if len(view.zone_centres):
            zones = self._marker(Marker, ns, "zones", 0, CUBE_LIST, np.zeros(3), view.zone_half_sizes[0] * 2,
                                 (0, 120, 200), alpha=0.3)
            P = self._t("geometry_msgs/msg/Point")
            zones.points = [P(x=float(x), y=float(y), z=float(z)) for x, y, z in view.zone_centres]
            out.append(zones)
        return self._t("visualization_msgs/msg/MarkerArray")(markers=out)

    def _marker(self, Marker, ns: int, space: str, mid: int, kind: int, centre, scale, rgb, alpha: float = 1.0):
        t = self._t
        action = DELETEALL if kind == DELETEALL else 0
        return Marker(
            header=self._header(ns, ODOM_FRAME), ns=space, id=mid, type=CUBE if kind == DELETEALL else kind,
            action=action,
            pose=t("geometry_msgs/msg/Pose")(position=t("geometry_msgs/msg/Point")(
                x=float(centre[0]), y=float(centre[1]), z=float(centre[2])),
                orientation=t("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0)),
            scale=t("geometry_msgs/msg/Vector3")(x=float(scale[0]), y=float(scale[1]), z=float(scale[2])),
            color=t("std_msgs/msg/ColorRGBA")(r=rgb[0] / 255, g=rgb[1] / 255, b=rgb[2] / 255, a=alpha),
            lifetime=t("builtin_interfaces/msg/Duration")(sec=0, nanosec=0), frame_locked=False, points=[], colors=[],
            texture_resource="", texture=t("sensor_msgs/msg/CompressedImage")(
                header=self._header(ns, ""), format="", data=np.zeros(0, np.uint8)),
            uv_coordinates=[], text="", mesh_resource="",
            mesh_file=t("visualization_msgs/msg/MeshFile")(filename="", data=np.zeros(0, np.uint8)),
            mesh_use_embedded_materials=False)
