"""`RosBag`: frames from a ROS 2 bag (`ros2 bag record`: a folder with metadata.yaml, an .mcap or a .db3).

Read with `rosbags` (pure Python: rosbag2 sqlite3 and MCAP storage, a typestore with every common message, no ROS
install), not with mcap + mcap-ros2-support, which read only MCAP: `ros2 bag record` wrote sqlite3 by default up to
Humble, and many teams' bags are .db3 folders.

Colour and depth are paired by header stamp within `max_pair_dt_s` (the nearest depth, each used once, like
message_filters' ApproximateTime); depth not aligned to colour is registered to it with the tf extrinsic and both
CameraInfos (`runtime.frames.align`, librealsense's rule). Poses come from the tf tree (REP 105: map or odom ->
base_link -> camera optical frame) or from nav_msgs/Odometry with T_base_cam (tf_static's, else the robot file's),
interpolated at the colour stamp and never extrapolated: frames outside the pose history are skipped with a warning.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from runtime.errors import Dynam3DError, EndOfStream, FrameError, PoseError, RecordingError
from runtime.frames.align import align_depth_to_color
from runtime.frames.depth_units import raw_to_depth_m
from runtime.frames.frame import Frame
from runtime.poses.poses import OutsideHistory, PoseSource, history_from_ns, pose_inside
from runtime.sources import bag_decode as dec
from runtime.sources.bag_tf import TfTree
from runtime.sources.bag_topics import INFO, ODOMETRY, TF, BagOptions, find_topics, topic_list
from runtime.sources.source import FrameSource

log = logging.getLogger(__name__)
MAX_PENDING = 64  # colour messages held while waiting for their depth, before they are given up


class RosBag(FrameSource):
    """A ROS 2 bag as a `FrameSource`; `T_base_cam`, `fps` and `calibration` describe it for `record`/`export-tum`."""

    decodes_in_read = True

    def __init__(self, path: Path, options: BagOptions | None = None, min_valid_depth: float = 0.0) -> None:
        from runtime.sources.bag_files import check_counts

        self.path = Path(path)
        self.options = options or BagOptions()
        self.name = f"rosbag:{self.path}"
        self.min_valid_depth = min_valid_depth
        if self.path.is_dir():
            check_counts(self.path)
        self._reader = self._open()
        try:
            self._setup()
        except BaseException:
            self.close()
            raise

    def _open(self):
        from rosbags.highlevel import AnyReader

        reader = AnyReader([self.path])
        try:
            reader.open()
        except Exception as exc:
            raise RecordingError(f"{self.path}: not a readable ROS 2 bag ({type(exc).__name__}: {exc}); it may be "
                                 "cut short or damaged: re-record it, or run `ros2 bag reindex` on its folder") from exc
        return reader

    def _messages(self, topics: list[str]) -> Iterator[tuple[str, int, bytes]]:
        """(topic, index on that topic, raw CDR) in log-time order; damage is a `RecordingError` naming both."""
        conns = [c for c in self._reader.connections if c.topic in topics]
        counts = dict.fromkeys(topics, 0)
        last = "the first message"
        it = self._reader.messages(connections=conns)
        while True:
            try:
                conn, _, raw = next(it)
            except StopIteration:
                return
            except Exception as exc:
                raise RecordingError(f"{self.path}: unreadable after {last} ({type(exc).__name__}: {exc}); the bag "
                                     "is cut short or damaged: re-record it or restore a copy") from exc
            i = counts[conn.topic]
            counts[conn.topic] = i + 1
            last = f"message {i} of {conn.topic}"
            yield conn.topic, i, raw

    def _decode(self, topic: str, i: int, raw: bytes):
        try:
            return self._reader.deserialize(raw, self._types[topic])
        except Exception as exc:
            raise RecordingError(f"{self.path}: {topic} message {i} could not be decoded as {self._types[topic]} "
                                 f"({type(exc).__name__}: {exc}); the bag is damaged") from exc

    def _setup(self) -> None:
        self._types = {c.topic: c.msgtype for c in self._reader.connections}
        self.topics = t = find_topics(self._types, self.options, self.path)
        tf_topics = [x for x in ("/tf", "/tf_static") if self._types.get(x) == TF]
        self.tree = TfTree(str(self.path))
        odom: list[tuple[int, np.ndarray]] = []
        self._odom_child = None
        infos: dict[str, tuple] = {}
        for topic, i, raw in self._messages(tf_topics + [t.info] + ([t.depth_info] if t.depth_info else []) +
                                            ([t.odom] if t.odom else [])):
            where = f"{self.path}: {topic} message {i}"
            msg = self._decode(topic, i, raw)
            if self._types[topic] == TF:
                for j, ts in enumerate(msg.transforms):
                    self.tree.add(ts.header.frame_id, ts.child_frame_id, dec.stamp_ns(ts), dec.transform_T(
                        ts.transform, f"{where} transform {j} ({ts.header.frame_id} -> {ts.child_frame_id})"),
                        topic == "/tf_static", where)
            elif self._types[topic] == INFO:
                infos.setdefault(topic, dec.camera_info(msg, where))
            elif self._types[topic] == ODOMETRY:
                odom.append((dec.stamp_ns(msg), dec.odometry_T(msg, where)))
                self._odom_child = self._odom_child or str(msg.child_frame_id).lstrip("/")
        self.tree.finish()
        if t.info not in infos:
            raise RecordingError(f"{self.path}: {t.info} holds no CameraInfo message; the colour intrinsics are "
                                 "needed: name the topic that has them with --info-topic")
        self.K, self.width, self.height, self._model, self._coeffs = infos[t.info]
        self._depth_info = infos.get(t.depth_info) if t.depth_info else None
        self._colour_frame = self._first_frame_id(t.rgb)
        self._depth_frame = self._first_frame_id(t.depth)
        self._odom = self._odometry(odom)
        self._choose_poses()
        n = next(c.msgcount for c in self._reader.connections if c.topic == t.rgb)
        span_s = (self._reader.end_time - self._reader.start_time) / 1e9
        self.fps = float(round((n - 1) / span_s, 3)) if n > 1 and span_s > 0 else 30.0
        self.calibration = {"T_base_cam": None if self.T_base_cam is None else self.T_base_cam.tolist(),
                            "fps": self.fps, "source": self.name}
        self._T_color_depth: np.ndarray | None = None
        self._index = 0
        self.skipped = {"unpaired": 0, "outside_poses": 0}
        self._pairs = self._iter_pairs()

    def _first_frame_id(self, topic: str) -> str:
        for _, i, raw in self._messages([topic]):
            return str(self._decode(topic, i, raw).header.frame_id).lstrip("/")
        raise RecordingError(f"{self.path}: {topic} has no messages; nothing to read. The bag's topics: "
                             f"{topic_list(self._types)}")

    def _odometry(self, samples: list[tuple[int, np.ndarray]]) -> PoseSource | None:
        return history_from_ns(samples, f"{self.path} {self.topics.odom}") if samples else None

    def _choose_poses(self) -> None:
        """tf when it places the camera in map/odom; else odometry with the mount from tf_static or the robot."""
        o = self.options
        cam = (o.camera_frame or self._colour_frame).lstrip("/")
        self.camera_frame = cam
        use_tf = self.options.odom_topic is None and (o.camera_frame is not None or cam in self.tree)
        if use_tf and not (self._odom is not None and cam in self.tree and not _reaches_world(self.tree, cam)):
            self.world_frame = self.tree.world_of(cam)  # a frame not in the tree, or a broken chain: named there
            chain = self.tree.chain(cam)
            base = (o.base_frame or "base_link").lstrip("/")
            if o.base_frame is not None and base not in chain:
                raise PoseError(f"{self.path}: --base-frame {base!r} is not on the camera's tf chain "
                                f"{' -> '.join(chain)}; give one of those frames")
            self.base_frame = base if base in chain else None
            self.T_base_cam = (self.tree.lookup(base, cam, 0.0) if self.base_frame and self.tree.is_static(cam, base)
                               else o.T_base_cam)
            self.pose_mode = "tf"
            return
        if self._odom is None:
            raise PoseError(f"{self.path}: no poses: no /tf chain places {cam!r} in map or odom and there is no "
                            f"nav_msgs/msg/Odometry topic (give --odom-topic). The bag's topics: "
                            f"{topic_list(self._types)}")
        base = (o.base_frame or self._odom_child or "base_link").lstrip("/")
        if self._odom_child and base != self._odom_child:
            raise PoseError(f"{self.path}: --base-frame {base!r} but {self.topics.odom} places "
                            f"{self._odom_child!r}; give --base-frame {self._odom_child}")
        self.base_frame, self.world_frame, self.pose_mode = base, "odom", "odometry"
        if cam in self.tree and base in self.tree.chain(cam):
            self.T_base_cam = self.tree.lookup(base, cam, 0.0)
        elif o.T_base_cam is not None:
            self.T_base_cam = np.asarray(o.T_base_cam, dtype=np.float64)
        else:
            raise PoseError(f"{self.path}: odometry places {base!r} but no /tf_static gives the camera's mount "
                            f"({base} -> {cam}); pass --robot ROBOT.toml (run, profile) so its T_base_cam places the "
                            "camera, or record the mount on /tf_static")

    def _pose(self, stamp_s: float) -> tuple[np.ndarray, np.ndarray | None]:
        if self.pose_mode == "tf":
            T_world_cam = self.tree.lookup(self.world_frame, self.camera_frame, stamp_s)
            base = self.base_frame
            return T_world_cam, None if base is None else self.tree.lookup(self.world_frame, base, stamp_s)
        T_world_base = pose_inside(self._odom, stamp_s)
        return T_world_base @ self.T_base_cam, T_world_base

    def _iter_pairs(self) -> Iterator[tuple[tuple, tuple]]:
        """((stamp ns, index, raw) colour, same depth) pairs in colour order; unpaired colour is skipped."""
        rgb, depth = self.topics.rgb, self.topics.depth
        bound = int(self.options.max_pair_dt_s * 1e9)
        colours: deque = deque()
        depths: deque = deque()
        for topic, i, raw in self._messages([rgb, depth]):
            try:
                stamp = dec.header_stamp_ns(raw)
            except Exception as exc:
                raise RecordingError(f"{self.path}: {topic} message {i} has no readable header ({exc})") from exc
            (colours if topic == rgb else depths).append((stamp, i, raw))
            yield from self._resolve(colours, depths, bound, final=False)
        yield from self._resolve(colours, depths, bound, final=True)

    def _resolve(self, colours: deque, depths: deque, bound: int, final: bool) -> Iterator[tuple[tuple, tuple]]:
        while colours:
            c = colours[0]
            while depths and depths[0][0] < c[0] - bound:
                depths.popleft()
            if not final and not (depths and depths[-1][0] > c[0] + bound) and len(colours) < MAX_PENDING:
                return
            colours.popleft()
            near = [k for k, d in enumerate(depths) if abs(d[0] - c[0]) <= bound]
            if not near:
                self.skipped["unpaired"] += 1
                log.warning("%s: %s message %d has no depth within %.0f ms; skipped", self.path, self.topics.rgb,
                            c[1], bound / 1e6)
                continue
            best = min(near, key=lambda k: abs(depths[k][0] - c[0]))
            d = depths[best]
            for _ in range(best + 1):
                depths.popleft()
            yield c, d

    def read(self, timeout_s: float = 1.0) -> Frame:
        while True:
            try:
                c, d = next(self._pairs)
            except StopIteration:
                raise EndOfStream(self._end_text()) from None
            stamp_s = c[0] / 1e9
            try:
                T_world_cam, T_world_base = self._pose(stamp_s)
            except OutsideHistory as exc:
                self.skipped["outside_poses"] += 1
                log.warning("%s: %s message %d skipped: no pose at its stamp, poses are never extrapolated (%s)",
                            self.path, self.topics.rgb, c[1], exc)
                continue
            return self._frame(c, d, stamp_s, T_world_cam, T_world_base)

    def _frame(self, c: tuple, d: tuple, stamp_s: float, T_world_cam, T_world_base) -> Frame:
        t = self.topics
        where_c, where_d = f"{self.path}: {t.rgb} message {c[1]}", f"{self.path}: {t.depth} message {d[1]}"
        rgb = dec.decode_colour(self._decode(t.rgb, c[1], c[2]), t.rgb_type, where_c)
        if rgb.shape[:2] != (self.height, self.width):
            raise RecordingError(f"{where_c}: image is {rgb.shape[1]}x{rgb.shape[0]} but {t.info} says "
                                 f"{self.width}x{self.height}; give the CameraInfo of this image with --info-topic")
        depth_msg = self._decode(t.depth, d[1], d[2])
        raw = dec.decode_depth(depth_msg, where_d)
        if str(depth_msg.header.frame_id).lstrip("/") != self._colour_frame:
            raw = self._register(raw, where_d, stamp_s)
        elif raw.shape != rgb.shape[:2]:
            raise RecordingError(f"{where_d}: depth is {raw.shape[1]}x{raw.shape[0]} in the colour frame but colour is"
                                 f" {self.width}x{self.height}; give the aligned depth topic with --depth-topic")
        index = self._index
        self._index += 1
        frame = Frame(rgb=rgb, depth_m=raw_to_depth_m(raw, dec.DEPTH_SCALE_M), K=self.K, stamp_s=stamp_s,
                      depth_scale_m=dec.DEPTH_SCALE_M, T_world_cam=T_world_cam, T_world_base=T_world_base,
                      index=index, source=self.name,
                      extras={"distortion_model": self._model, "distortion_coeffs": list(self._coeffs)})
        if self.min_valid_depth > 0 and frame.valid_depth_fraction < self.min_valid_depth:
            raise FrameError(f"{where_d}: only {frame.valid_depth_fraction:.1%} valid depth (need "
                             f"{self.min_valid_depth:.0%}); the frame is skipped, the next read continues")
        return frame

    def _register(self, raw: np.ndarray, where: str, stamp_s: float) -> np.ndarray:
        if self._depth_info is None:
            raise RecordingError(f"{where}: depth ({self._depth_frame}) is not aligned to colour "
                                 f"({self._colour_frame}) and no CameraInfo is beside {self.topics.depth}; record the"
                                 " depth camera_info, or the aligned_depth_to_color topic")
        K_d, w_d, h_d = self._depth_info[:3]
        if raw.shape != (h_d, w_d):
            raise RecordingError(f"{where}: depth is {raw.shape[1]}x{raw.shape[0]} but its CameraInfo says {w_d}x{h_d}")
        if self._T_color_depth is None:
            T = self.tree.lookup(self._colour_frame, self._depth_frame, stamp_s)
            if not self.tree.is_static(self._depth_frame, self.tree.root(self._depth_frame)):
                return align_depth_to_color(raw, K_d, self.K, (self.width, self.height), T, dec.DEPTH_SCALE_M,
                                            np.asarray(self._coeffs[:5]) if len(self._coeffs) >= 5 else None)
            self._T_color_depth = T
        coeffs = np.asarray(self._coeffs[:5]) if len(self._coeffs) >= 5 else None
        return align_depth_to_color(raw, K_d, self.K, (self.width, self.height), self._T_color_depth,
                                    dec.DEPTH_SCALE_M, coeffs)

    def _end_text(self) -> str:
        if self._index == 0 and self.skipped["outside_poses"]:
            raise PoseError(f"{self.path}: every frame is outside the pose history ({self.skipped['outside_poses']} "
                            f"skipped; poses from {self.pose_mode}); record poses for the whole sequence")
        return f"{self.path}: end of bag after {self._index} frames"

    def close(self) -> None:
        reader = getattr(self, "_reader", None)
        if reader is not None:
            self._reader = None
            try:
                reader.close()
            except Dynam3DError:
                raise
            except Exception:  # a reader that failed half-open has nothing left to release
                pass


def _reaches_world(tree: TfTree, frame: str) -> bool:
    return any(w in tree.chain(frame) for w in ("map", "odom"))
