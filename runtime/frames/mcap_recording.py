"""MCAP recordings (zstd chunks, ROS 2 schemas): `McapWriter` for `dynam3d record` and `McapRecording`, a FrameSource.

Topics per frame, all stamped with the frame stamp (header stamp = log time):
  /camera/color/image_raw (sensor_msgs/Image rgb8), /camera/aligned_depth_to_color/image_raw (Image 16UC1 in the
  source's raw units; 32FC1 metres is read too), /camera/color/camera_info (CameraInfo), /camera/pose and /base/pose
  (geometry_msgs/PoseStamped: T_world_cam, T_world_base, when known), /camera/instance_mask (Image mono16, ground
  truth), /dynam3d/frame (JSON: index, depth_scale_m). /dynam3d/calibration (JSON) holds T_base_cam and fps once.
Any other JSON topic (commands, base feedback) goes through `write_json` and comes back from `iter_json`.
"""

from __future__ import annotations

import json
import logging
import struct
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from runtime.errors import EndOfStream, FrameError, RecordingError
from runtime.frames import ros2_msgs
from runtime.frames.depth_units import depth_m_to_raw, raw_to_depth_m
from runtime.frames.frame import Frame
from runtime.frames.source import FrameSource
from runtime.frames.stamps import from_ns, to_ns
from runtime.geometry.transforms import pose_tq_with_hint, tq_to_pose

log = logging.getLogger(__name__)

RGB_TOPIC = "/camera/color/image_raw"
DEPTH_TOPIC = "/camera/aligned_depth_to_color/image_raw"
INFO_TOPIC = "/camera/color/camera_info"
CAM_POSE_TOPIC = "/camera/pose"
BASE_POSE_TOPIC = "/base/pose"
MASK_TOPIC = "/camera/instance_mask"
FRAME_TOPIC = "/dynam3d/frame"
CALIBRATION_TOPIC = "/dynam3d/calibration"
FRAME_TOPICS = {RGB_TOPIC, DEPTH_TOPIC, INFO_TOPIC, CAM_POSE_TOPIC, BASE_POSE_TOPIC, MASK_TOPIC, FRAME_TOPIC}


class McapWriter:
    """Append frames (and JSON records) to a single-file MCAP with zstd-compressed chunks."""

    def __init__(
        self,
        path: Path,
        T_base_cam: np.ndarray | None = None,
        fps: float = 30.0,
        overwrite: bool = False,
        chunk_size: int = 4 * 1024 * 1024,
    ) -> None:
        from mcap.well_known import MessageEncoding, SchemaEncoding
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise RecordingError(f"{self.path}: file exists; choose another --out or pass --force")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._w = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile="ros2", library="dynam3d-edge")
        self._schema_ids = {
            name: self._w.register_schema(name, SchemaEncoding.ROS2, text.encode())
            for name, text in ros2_msgs.SCHEMAS.items()
        }
        self._json_schema = self._w.register_schema(
            "dynam3d/json", SchemaEncoding.JSONSchema, json.dumps({"type": "object"}).encode()
        )
        self._channels: dict[str, int] = {}
        self._cdr, self._json = MessageEncoding.CDR, MessageEncoding.JSON
        self.T_base_cam = None if T_base_cam is None else np.asarray(T_base_cam, dtype=np.float64)
        self.fps = fps
        self.count = 0
        self._closed = False

    def _channel(self, topic: str, schema: str | None) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            if schema is None:
                ch = self._w.register_channel(topic, self._json, self._json_schema)
            else:
                ch = self._w.register_channel(topic, self._cdr, self._schema_ids[schema])
            self._channels[topic] = ch
        return ch

    def _put(self, topic: str, schema: str | None, ns: int, data: bytes) -> None:
        self._w.add_message(self._channel(topic, schema), log_time=ns, data=data, publish_time=ns)

    def write_json(self, topic: str, stamp_s: float, record: dict) -> None:
        """Log a JSON object on `topic` at `stamp_s` (motion commands, base feedback, loop events)."""
        if self._closed:
            raise RecordingError(f"{self.path}: writer is closed")
        self._put(topic, None, to_ns(stamp_s), json.dumps(record, default=_json_default).encode())

    def write_frame(self, frame: Frame) -> None:
        """Write one frame: colour, raw depth, camera info, poses and mask when present."""
        if self._closed:
            raise RecordingError(f"{self.path}: writer is closed")
        ns = to_ns(frame.stamp_s)
        if self.count == 0:
            cal = {
                "width": frame.width,
                "height": frame.height,
                "fps": self.fps,
                "depth_scale_m": frame.depth_scale_m,
                "T_base_cam": None if self.T_base_cam is None else self.T_base_cam.tolist(),
                "source": frame.source,
            }
            self._put(CALIBRATION_TOPIC, None, ns, json.dumps(cal).encode())
            self._w.add_metadata("dynam3d.calibration", {k: json.dumps(v) for k, v in cal.items()})
        where = f"{self.path}: frame {frame.index}"
        raw = depth_m_to_raw(frame.depth_m, frame.depth_scale_m, where)
        self._put(RGB_TOPIC, "sensor_msgs/msg/Image", ns, ros2_msgs.encode_image(ns, "camera_color_optical_frame",
                                                                                 frame.rgb, "rgb8"))
        self._put(DEPTH_TOPIC, "sensor_msgs/msg/Image", ns,
                  ros2_msgs.encode_image(ns, "camera_color_optical_frame", raw, "16UC1"))
        d = list(frame.extras.get("distortion_coeffs", [0.0] * 5))
        model = str(frame.extras.get("distortion_model", "plumb_bob"))
        self._put(INFO_TOPIC, "sensor_msgs/msg/CameraInfo", ns, ros2_msgs.encode_camera_info(
            ns, "camera_color_optical_frame", frame.width, frame.height, frame.K, model, d))
        if frame.T_world_cam is not None:
            t, q = pose_tq_with_hint(frame.T_world_cam, frame.extras.get("pose_tq", {}).get("T_world_cam"))
            self._put(CAM_POSE_TOPIC, "geometry_msgs/msg/PoseStamped", ns, ros2_msgs.encode_pose_stamped(ns, "world",
                                                                                                      t, q))
        T_world_base = frame.T_world_base
        if T_world_base is not None:
            t, q = pose_tq_with_hint(np.asarray(T_world_base), frame.extras.get("pose_tq", {}).get("T_world_base"))
            self._put(BASE_POSE_TOPIC, "geometry_msgs/msg/PoseStamped", ns,
                      ros2_msgs.encode_pose_stamped(ns, "world", t, q))
        if frame.instance_mask is not None:
            mask = np.asarray(frame.instance_mask)
            if mask.min(initial=0) < 0 or mask.max(initial=0) > 65535:
                raise FrameError(f"{where}: instance ids must fit 0..65535")
            self._put(MASK_TOPIC, "sensor_msgs/msg/Image", ns,
                      ros2_msgs.encode_image(ns, "camera_color_optical_frame", mask.astype(np.uint16), "mono16"))
        info = {"index": frame.index, "depth_scale_m": frame.depth_scale_m, "source": frame.source}
        self._put(FRAME_TOPIC, None, ns, json.dumps(info).encode())
        self.count += 1

    def close(self) -> None:
        """Finish the file (summary, index); safe to call twice."""
        if not self._closed:
            self._closed = True
            self._w.finish()
            self._file.close()

    def __enter__(self) -> McapWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _json_default(obj: object):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


class McapRecording(FrameSource):
    """Play an MCAP recording back frame by frame, in log-time order (a FrameSource).

    Messages sharing a stamp make one frame. `min_valid_depth` > 0 turns a frame with less valid depth into a
    `FrameError` naming the file, stamp and depth topic; the reader has moved past it, so the next `read` continues.
    """

    decodes_in_read = True

    def __init__(self, path: Path, min_valid_depth: float = 0.0) -> None:
        self.path = Path(path)
        self.name = f"mcap:{self.path}"
        self.min_valid_depth = min_valid_depth
        if not self.path.exists():
            raise RecordingError(f"{self.path}: recording not found")
        with open(self.path, "rb") as f:
            magic = f.read(8)
        if magic != b"\x89MCAP0\r\n":
            raise RecordingError(
                f"{self.path}: not an MCAP file (bad magic {magic!r}); record one with `dynam3d record`"
            )
        self.calibration: dict = {}
        self._index = 0
        self._messages = self._iter_frames()

    def _iter_messages(self) -> Iterator[tuple[str, str, int, object]]:
        """(topic, schema name, log_time ns, decoded message or dict) in log-time order."""
        from mcap.exceptions import McapError
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory

        factory = DecoderFactory()
        decoders: dict[int, object] = {}
        try:
            with open(self.path, "rb") as f:
                reader = make_reader(f)
                for schema, channel, message in reader.iter_messages(log_time_order=True):
                    if channel.message_encoding == "json":
                        yield channel.topic, "json", message.log_time, json.loads(message.data)
                        continue
                    if schema is None or channel.message_encoding != "cdr":
                        continue
                    dec = decoders.get(schema.id)
                    if dec is None:
                        dec = decoders[schema.id] = factory.decoder_for(channel.message_encoding, schema)
                    yield channel.topic, schema.name, message.log_time, dec(message.data)  # type: ignore[operator]
        except (McapError, EOFError, ValueError, KeyError, struct.error) as exc:
            raise RecordingError(f"{self.path}: the MCAP file is damaged or truncated ({exc})") from exc

    def _iter_frames(self) -> Iterator[dict]:
        group: dict = {}
        group_ns = None
        for topic, _schema, ns, msg in self._iter_messages():
            if topic == CALIBRATION_TOPIC:
                self.calibration = dict(msg)  # type: ignore[arg-type]
                continue
            if topic not in FRAME_TOPICS:
                continue
            if group_ns is not None and ns != group_ns:
                if group:
                    yield {"ns": group_ns, **group}
                group = {}
            group_ns = ns
            group[topic] = msg
        if group:
            yield {"ns": group_ns, **group}

    def iter_json(self, topic: str | None = None) -> Iterator[tuple[str, float, dict]]:
        """(topic, stamp_s, record) of every JSON message (optionally one topic), e.g. logged commands."""
        for t, schema, ns, msg in self._iter_messages():
            if schema == "json" and (topic is None or t == topic):
                yield t, from_ns(ns), msg  # type: ignore[misc]

    def read(self, timeout_s: float = 1.0) -> Frame:
        while True:
            group = next(self._messages, None)
            if group is None:
                raise EndOfStream(f"{self.name}: end of recording after {self._index} frames")
            if RGB_TOPIC in group and DEPTH_TOPIC in group and INFO_TOPIC in group:
                break
            log.warning("%s: t=%d ns has no complete colour+depth+info set; skipped", self.name, group["ns"])
        i = self._index
        self._index += 1
        return self._frame(group, i)

    def _frame(self, g: dict, i: int) -> Frame:
        ns = g["ns"]
        where = f"{self.path} t={ns} ns"
        info = g[INFO_TOPIC]
        rgb = _image_array(g[RGB_TOPIC], f"{where} {RGB_TOPIC}")
        if rgb.ndim != 3:
            raise FrameError(f"{where} {RGB_TOPIC}: colour must be rgb8 or bgr8, got {g[RGB_TOPIC].encoding}")
        meta = g.get(FRAME_TOPIC, {})
        depth_scale_m = float(meta.get("depth_scale_m", self.calibration.get("depth_scale_m", 0.001)))
        dmsg = g[DEPTH_TOPIC]
        depth_raw = _image_array(dmsg, f"{where} {DEPTH_TOPIC}")
        if depth_raw.shape != rgb.shape[:2]:
            raise FrameError(
                f"{where} {DEPTH_TOPIC}: depth is {depth_raw.shape[1]}x{depth_raw.shape[0]} but colour is "
                f"{rgb.shape[1]}x{rgb.shape[0]}; record depth aligned to colour"
            )
        if depth_raw.dtype == np.float32:
            depth_m = depth_raw
        else:
            depth_m = raw_to_depth_m(depth_raw, depth_scale_m)
        extras: dict = {"distortion_model": info.distortion_model, "distortion_coeffs": list(info.d)}
        extras["pose_tq"] = {}
        if BASE_POSE_TOPIC in g:
            extras["T_world_base"] = _pose(g[BASE_POSE_TOPIC])
            extras["pose_tq"]["T_world_base"] = _tq(g[BASE_POSE_TOPIC])
        if CAM_POSE_TOPIC in g:
            extras["pose_tq"]["T_world_cam"] = _tq(g[CAM_POSE_TOPIC])
        mask = _image_array(g[MASK_TOPIC], f"{where} {MASK_TOPIC}") if MASK_TOPIC in g else None
        frame = Frame(
            T_world_base=extras.pop("T_world_base", None),
            rgb=rgb,
            depth_m=depth_m,
            K=np.asarray(info.k, dtype=np.float64).reshape(3, 3),
            stamp_s=from_ns(ns),
            depth_scale_m=depth_scale_m,
            T_world_cam=_pose(g[CAM_POSE_TOPIC]) if CAM_POSE_TOPIC in g else None,
            index=i,
            source=self.name,
            instance_mask=mask,
            extras=extras,
        )
        if self.min_valid_depth > 0 and frame.valid_depth_fraction < self.min_valid_depth:
            raise FrameError(
                f"{where} {DEPTH_TOPIC}: frame {i} has only {frame.valid_depth_fraction:.1%} valid depth (need "
                f"{self.min_valid_depth:.0%}; zeros and NaN are invalid): check the depth stream or skip the frame"
            )
        return frame


_ENCODINGS = {"rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3), "16UC1": (np.uint16, 1), "mono16": (np.uint16, 1),
              "32FC1": (np.float32, 1), "mono8": (np.uint8, 1)}


def _image_array(msg, where: str) -> np.ndarray:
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


def _tq(msg) -> tuple[np.ndarray, np.ndarray]:
    p, o = msg.pose.position, msg.pose.orientation
    return np.array([p.x, p.y, p.z]), np.array([o.x, o.y, o.z, o.w])


def _pose(msg) -> np.ndarray:
    return tq_to_pose(*_tq(msg))
