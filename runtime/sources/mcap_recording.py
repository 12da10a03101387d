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
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from runtime.errors import Dynam3DError, EndOfStream, FrameError, RecordingError
from runtime.frames.checks import check_depth_scale, check_intrinsics
from runtime.frames.depth_units import depth_m_to_raw, raw_to_depth_m
from runtime.frames.frame import Frame
from runtime.geometry.transforms import pose_tq_with_hint, tq_to_pose
from runtime.poses.stamps import from_ns, to_ns
from runtime.sources import ros2_msgs
from runtime.sources.mcap_decode import image_array, pose_tq
from runtime.sources.source import FrameSource

log = logging.getLogger(__name__)

RGB_TOPIC = "/camera/color/image_raw"
DEPTH_TOPIC = "/camera/aligned_depth_to_color/image_raw"
INFO_TOPIC = "/camera/color/camera_info"
CAM_POSE_TOPIC = "/camera/pose"
BASE_POSE_TOPIC = "/base/pose"
MASK_TOPIC = "/camera/instance_mask"
FRAME_TOPIC = "/dynam3d/frame"
CALIBRATION_TOPIC = "/dynam3d/calibration"
MCAP_MAGIC = b"\x89MCAP0\r\n"
FRAME_TOPICS = {RGB_TOPIC, DEPTH_TOPIC, INFO_TOPIC, CAM_POSE_TOPIC, BASE_POSE_TOPIC, MASK_TOPIC, FRAME_TOPIC}


class McapWriter:
    """Append frames (and JSON records) to a single-file MCAP with zstd-compressed chunks."""

    def __init__(
        self,
        path: Path,
        T_base_cam: np.ndarray | None = None,
        fps: float = 30.0,
        overwrite: bool = False,
        chunk_size: int = 1024 * 1024,  # about one 640x480 frame: a killed writer loses about one frame
    ) -> None:
        from mcap.well_known import MessageEncoding, SchemaEncoding
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        if self.path.is_dir():
            raise RecordingError(f"{self.path}: is a folder; give the recording's file name (*.mcap)")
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
        self._channels: dict[str, int] = {}
        self._cdr, self._json = MessageEncoding.CDR, MessageEncoding.JSON
        self.T_base_cam = None if T_base_cam is None else np.asarray(T_base_cam, dtype=np.float64)
        self.fps = fps
        self.count = 0
        self._closed = False
        # the ROS views' memory cloud is encoded and written on their own thread (ros_views): one writer at a time
        self._lock = threading.Lock()

    def _channel(self, topic: str, schema: str | None) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            if schema is None:
                # schemaless JSON (schema id 0, MCAP's self-describing encoding): Foxglove shows it, and ROS 2
                # readers (rosbags, ros2 bag) that know no JSON schema encoding still open the file
                ch = self._w.register_channel(topic, self._json, 0)
            else:
                ch = self._w.register_channel(topic, self._cdr, self._schema_ids[schema])
            self._channels[topic] = ch
        return ch

    def _put(self, topic: str, schema: str | None, ns: int, data: bytes) -> None:
        with self._lock:
            self._w.add_message(self._channel(topic, schema), log_time=ns, data=data, publish_time=ns)

    def write_json(self, topic: str, stamp_s: float, record: dict | bytes) -> None:
        """Log a JSON object (or its encoding) on `topic` at `stamp_s` (motion commands, base feedback, loop events)."""
        if self._closed:
            raise RecordingError(f"{self.path}: writer is closed")
        data = record if isinstance(record, bytes) else json.dumps(record, default=_json_default).encode()
        self._put(topic, None, to_ns(stamp_s), data)

    def write_cdr(self, topic: str, schema_name: str, schema_text: str, stamp_ns: int, data: bytes) -> None:
        """Log a CDR-encoded ROS 2 message of a schema beyond ros2_msgs' (tf, clouds, markers: `ros_views`)."""
        if self._closed:
            raise RecordingError(f"{self.path}: writer is closed")
        with self._lock:
            if schema_name not in self._schema_ids:
                self._schema_ids[schema_name] = self._w.register_schema(schema_name, "ros2msg", schema_text.encode())
        self._put(topic, schema_name, stamp_ns, data)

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
            with self._lock:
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
                raise FrameError(f"{where}: instance ids must fit 0..65535; renumber the instances of the mask")
            self._put(MASK_TOPIC, "sensor_msgs/msg/Image", ns,
                      ros2_msgs.encode_image(ns, "camera_color_optical_frame", mask.astype(np.uint16), "mono16"))
        info = {"index": frame.index, "depth_scale_m": frame.depth_scale_m, "source": frame.source}
        self._put(FRAME_TOPIC, None, ns, json.dumps(info).encode())
        self.count += 1

    def close(self) -> None:
        """Finish the file (summary, index); safe to call twice."""
        with self._lock:
            if not self._closed:
                self._closed = True
                self._w.finish()
                self._file.close()

    def abort(self) -> None:
        """Close the file without finishing it (after a write failed); what was written stays readable."""
        self._closed = True
        try:
            self._file.close()
        except OSError:
            pass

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
            raise RecordingError(f"{self.path}: recording not found; check the path (`dynam3d record --out X.mcap` "
                                 f"writes one)")
        if self.path.is_dir():
            raise RecordingError(f"{self.path}: is a folder; an MCAP recording is one file (give the .mcap inside)")
        with open(self.path, "rb") as f:
            magic = f.read(8)
        if magic != MCAP_MAGIC:
            raise RecordingError(
                f"{self.path}: not an MCAP file (bad magic {magic!r}); record one with `dynam3d record`"
            )
        self.calibration: dict = {}
        self.lost: str | None = None  # what a damaged or unfinished file could not give (None: nothing lost)
        self._skipped: dict[str, int] = {}
        self._index = 0
        self._messages = self._iter_frames()

    def _iter_messages(self) -> Iterator[tuple[str, str, int, object]]:
        """(topic, schema name, log_time ns, decoded message or dict) in log-time order.

        A file with its summary is read with the seeking reader, chunk CRCs checked; damage anywhere is a
        `RecordingError`. A file without one (the writer was killed, or the file was cut) is read in file order with
        the stream reader as far as it is readable; what was lost is logged as a warning.
        """
        from mcap.reader import NonSeekingReader, SeekingReader
        from mcap_ros2.decoder import DecoderFactory

        factory = DecoderFactory()
        decoders: dict[int, object] = {}
        size = self.path.stat().st_size
        complete = _has_footer(self.path, size)
        yielded = 0
        with open(self.path, "rb") as f:
            try:
                if complete:
                    messages = SeekingReader(f, validate_crcs=True).iter_messages(log_time_order=True)
                else:
                    messages = NonSeekingReader(f, validate_crcs=True).iter_messages(log_time_order=False)
                for schema, channel, message in messages:
                    if channel.message_encoding == "json":
                        item = (channel.topic, "json", message.log_time, json.loads(message.data))
                    elif schema is None or channel.message_encoding != "cdr" or channel.topic not in FRAME_TOPICS:
                        continue  # ROS views (tf, memory clouds, markers) are for ROS tools: not decoded here
                    else:
                        dec = decoders.get(schema.id)
                        if dec is None:
                            dec = decoders[schema.id] = factory.decoder_for(channel.message_encoding, schema)
                        item = (channel.topic, schema.name, message.log_time, dec(message.data))  # type: ignore
                    yielded += 1
                    yield item
            except Dynam3DError:
                raise
            except Exception as exc:  # any parser/decompressor failure on untrusted bytes: the file is damaged
                at = _tell(f)
                cut = type(exc).__name__ in ("EndOfFile", "EOFError")
                where = f"it ends inside a record at byte {size} (cut short)" if cut else (
                    f"it is damaged near byte {at} of {size} ({type(exc).__name__}: {exc})")
                if complete or yielded == 0:
                    raise RecordingError(
                        f"{self.path}: unreadable MCAP: {where}; {self._frames_read_text()}re-record it or restore a "
                        "copy"
                    ) from exc
                self.lost = where
        if not complete:
            self.lost = self.lost or "no summary section"
            log.warning(
                "%s: the recording has no summary (the writer was killed or the file was cut): read %d messages "
                "in file order; %s: anything after them is lost", self.path, yielded, self.lost
            )

    def _frames_read_text(self) -> str:
        return f"{self._index} frame(s) were read before it; " if self._index else ""

    def _iter_frames(self) -> Iterator[dict]:
        group: dict = {}
        group_ns = None
        for topic, _schema, ns, msg in self._iter_messages():
            if topic == CALIBRATION_TOPIC:
                self.calibration = dict(msg) if isinstance(msg, dict) else {}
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
                if self._index == 0:
                    raise RecordingError(self._no_frames_text())
                raise EndOfStream(f"{self.name}: end of recording after {self._index} frames")
            if RGB_TOPIC in group and DEPTH_TOPIC in group and INFO_TOPIC in group:
                break
            have = "+".join(sorted(t.rsplit("/", 2)[-2] if t.endswith("image_raw") else t.rsplit("/", 1)[-1]
                                   for t in group if t != "ns"))
            self._skipped[have] = self._skipped.get(have, 0) + 1
            log.warning("%s: t=%d ns has no complete colour+depth+info set (only %s); skipped", self.name,
                        group["ns"], have or "nothing")
        i = self._index
        self._index += 1
        try:
            return self._frame(group, i)
        except (ValueError, TypeError, AttributeError, IndexError, KeyError) as exc:  # a malformed message
            raise FrameError(f"{self.path} t={group['ns']} ns: malformed frame message ({type(exc).__name__}: "
                             f"{exc}); the recording is damaged: re-record it or restore a copy") from exc

    def _no_frames_text(self) -> str:
        """Why a recording gave no frame at all: which topics it had instead."""
        if self._skipped:
            seen = ", ".join(f"{n} stamp(s) with only {k or 'nothing'}" for k, n in sorted(self._skipped.items()))
            why = f"{seen}; a frame needs {RGB_TOPIC}, {DEPTH_TOPIC} and {INFO_TOPIC} at one stamp"
        else:
            why = "no messages on the frame topics"
        lost = f" ({self.lost})" if self.lost else ""
        return f"{self.path}: holds no complete frame{lost}: {why}; record one with `dynam3d record`"

    def _frame(self, g: dict, i: int) -> Frame:
        ns = g["ns"]
        where = f"{self.path} t={ns} ns"
        info = g[INFO_TOPIC]
        rgb = image_array(g[RGB_TOPIC], f"{where} {RGB_TOPIC}")
        if rgb.ndim != 3:
            raise FrameError(f"{where} {RGB_TOPIC}: colour must be rgb8 or bgr8, got {g[RGB_TOPIC].encoding}; "
                             f"record the colour stream as rgb8 (`dynam3d record` does)")
        meta = g.get(FRAME_TOPIC, {})
        meta = meta if isinstance(meta, dict) else {}
        cal = self.calibration if isinstance(self.calibration, dict) else {}
        depth_scale_m = check_depth_scale(meta.get("depth_scale_m", cal.get("depth_scale_m", 0.001)),
                                          f"{where} {FRAME_TOPIC}", FrameError)
        dmsg = g[DEPTH_TOPIC]
        depth_raw = image_array(dmsg, f"{where} {DEPTH_TOPIC}")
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
            extras["pose_tq"]["T_world_base"] = pose_tq(g[BASE_POSE_TOPIC], f"{where} {BASE_POSE_TOPIC}")
            extras["T_world_base"] = tq_to_pose(*extras["pose_tq"]["T_world_base"])
        if CAM_POSE_TOPIC in g:
            extras["pose_tq"]["T_world_cam"] = pose_tq(g[CAM_POSE_TOPIC], f"{where} {CAM_POSE_TOPIC}")
        mask = image_array(g[MASK_TOPIC], f"{where} {MASK_TOPIC}") if MASK_TOPIC in g else None
        frame = Frame(
            T_world_base=extras.pop("T_world_base", None),
            rgb=rgb,
            depth_m=depth_m,
            K=check_intrinsics(info.k, rgb.shape[1], rgb.shape[0], f"{where} {INFO_TOPIC}", FrameError),
            stamp_s=from_ns(ns),
            depth_scale_m=depth_scale_m,
            T_world_cam=tq_to_pose(*extras["pose_tq"]["T_world_cam"]) if CAM_POSE_TOPIC in g else None,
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


def _has_footer(path: Path, size: int) -> bool:
    """True when the file ends with the MCAP magic, i.e. the writer finished it (summary and footer written)."""
    if size < 16:
        return False
    with open(path, "rb") as f:
        f.seek(size - 8)
        return f.read(8) == MCAP_MAGIC


def _tell(f) -> int:
    try:
        return int(f.tell())
    except (OSError, ValueError):
        return -1
