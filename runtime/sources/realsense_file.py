"""`RealSenseFile`: deterministic playback of RealSense .bag (rosbag1) and .db3 (rosbag2) recordings.

The per-sensor reader of io-ecosystem.md §1.5, never `rs.pipeline` sync: load the device, open every sensor, pause
playback, start all sensors, resume, and pair depth with colour ourselves by timestamp. Playback runs in non-real-time
mode and each frame's pixels are copied into a bounded queue from the sensor callback, so the reader throttles the
file instead of dropping frames (a bounded `rs.frame_queue(keep_frames=True)` deadlocks playback in 2.59.1 once it
fills, and an unbounded one holds the whole file in memory). Depth is aligned to colour with `align.py`.
"""

from __future__ import annotations

import logging
import queue
import threading
from pathlib import Path

import numpy as np

from runtime.errors import EndOfStream, FrameError, RecordingError
from runtime.frames.align import align_depth_to_color
from runtime.frames.checks import check_depth_scale, check_intrinsics
from runtime.frames.depth_units import raw_to_depth_m
from runtime.frames.frame import Frame
from runtime.sources._realsense import extrinsics_T, frame_array, import_rs, intrinsics_K
from runtime.sources.source import FrameSource

log = logging.getLogger(__name__)


class RealSenseFile(FrameSource):
    """Frames of a RealSense recording: colour with depth aligned to it, the file's depth scale and intrinsics.

    Each colour frame is paired with the nearest depth frame within `max_pair_dt_s` (each depth used once); a colour
    frame with no depth that close is skipped with a warning. `stamp_s` is the device timestamp in seconds.
    """

    def __init__(
        self, path: Path, min_valid_depth: float = 0.0, max_pair_dt_s: float = 0.2, queue_size: int = 8,
        end_grace_s: float = 1.0,
    ) -> None:
        self.path = Path(path)
        self.name = f"realsense-file:{self.path}"
        self.min_valid_depth = min_valid_depth
        self.max_pair_dt_s = max_pair_dt_s
        self.end_grace_s = end_grace_s
        if not self.path.exists():
            raise RecordingError(f"{self.path}: recording not found; check the path (a .bag or .db3 written by "
                                 f"realsense-viewer or rs.recorder)")
        rs = self._rs = import_rs()
        self._ctx = rs.context()
        try:
            self._device = self._ctx.load_device(str(self.path))
        except RuntimeError as exc:
            raise RecordingError(
                f"{self.path}: not a RealSense recording ({exc}); give a .bag or .db3 written by realsense-viewer "
                "or rs.recorder (pyrealsense2 >= 2.59 for .db3)"
            ) from exc
        self._playback = self._device.as_playback()
        self._playback.set_real_time(False)
        self._select_streams()
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._stop = threading.Event()
        self._depth: list[tuple[int, float, np.ndarray]] = []
        self._color: list[tuple[int, float, np.ndarray]] = []
        self._ended = False
        self._index = 0
        self._closed = False
        self._started = False

    def _select_streams(self) -> None:
        rs = self._rs
        self._sensors: list = []
        depth_p = color_p = None
        self._depth_sensor = None
        for sensor in self._device.query_sensors():
            chosen = []
            for p in sensor.get_stream_profiles():
                if p.stream_type() == rs.stream.depth and p.format() == rs.format.z16 and depth_p is None:
                    depth_p = p.as_video_stream_profile()
                    self._depth_sensor = sensor
                    chosen.append(p)
                elif (p.stream_type() == rs.stream.color and color_p is None
                      and p.format() in (rs.format.rgb8, rs.format.bgr8, rs.format.rgba8, rs.format.bgra8)):
                    color_p = p.as_video_stream_profile()
                    chosen.append(p)
            if chosen:
                self._sensors.append((sensor, chosen))
        if depth_p is None or color_p is None:
            raise RecordingError(
                f"{self.path}: needs a z16 depth and an RGB colour stream, found "
                f"{'depth' if depth_p else 'no depth'} and {'colour' if color_p else 'no colour'}; record both streams"
            )
        self.depth_scale_m = float(self._depth_sensor.as_depth_sensor().get_depth_scale())
        di, ci = depth_p.get_intrinsics(), color_p.get_intrinsics()
        self.depth_scale_m = check_depth_scale(self.depth_scale_m, f"{self.path}: depth sensor", RecordingError)
        self.depth_K = check_intrinsics(intrinsics_K(di), di.width, di.height, f"{self.path}: depth intrinsics",
                                        RecordingError)
        self.K = check_intrinsics(intrinsics_K(ci), ci.width, ci.height, f"{self.path}: colour intrinsics",
                                  RecordingError)
        self.color_size = (ci.width, ci.height)
        self.depth_size = (di.width, di.height)
        self.distortion_model = str(ci.model).split(".")[-1]
        self.distortion_coeffs = [float(c) for c in ci.coeffs]
        self.T_color_depth = extrinsics_T(depth_p.get_extrinsics_to(color_p))
        self.fps = float(color_p.fps())
        self._already_aligned = (
            self.depth_size == self.color_size and np.allclose(self.depth_K, self.K)
            and np.allclose(self.T_color_depth, np.eye(4))
        )

    def _on_frame(self, frame) -> None:
        kind, arr = frame_array(self._rs, frame)
        item = (kind, int(frame.get_frame_number()), float(frame.get_timestamp()) / 1000.0, arr)
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    def _start(self) -> None:
        rs = self._rs
        for sensor, profiles in self._sensors:
            sensor.open(profiles)
        self._playback.pause()
        for sensor, _ in self._sensors:
            sensor.start(self._on_frame)
        self._playback.resume()
        self._started = True
        self._stopped_status = rs.playback_status.stopped

    def _pull(self) -> bool:
        """Move one frame from the queue into the per-stream buffers; False once the file is exhausted.

        The playback reports `stopped` as soon as it has read the file, while callbacks may still be delivering, so
        the end is `stopped` plus `end_grace_s` without a frame.
        """
        waited = 0.0
        while True:
            try:
                kind, number, stamp_s, arr = self._queue.get(timeout=0.1)
                break
            except queue.Empty:
                if self._playback.current_status() != self._stopped_status:
                    waited = 0.0
                    continue
                waited += 0.1
                if waited >= self.end_grace_s:
                    return False
        if kind == "depth":
            self._depth.append((number, stamp_s, arr))
        elif kind == "color":
            self._color.append((number, stamp_s, arr))
        return True

    def _next_pair(self):
        while True:
            if self._color and self._depth:
                _, tc, _ = self._color[0]
                if self._depth[-1][1] >= tc or self._ended:
                    dts = [abs(t - tc) for _, t, _ in self._depth]
                    j = int(np.argmin(dts))
                    color = self._color.pop(0)
                    if dts[j] > self.max_pair_dt_s:
                        log.warning("%s: colour frame %d has no depth within %.3f s; skipped", self.name, color[0],
                                    self.max_pair_dt_s)
                        continue
                    depth = self._depth[j]
                    del self._depth[: j + 1]
                    return color, depth
            if self._ended:
                return None
            if not self._pull():
                self._ended = True

    def read(self, timeout_s: float = 1.0) -> Frame:
        if self._closed:
            raise EndOfStream(f"{self.name}: closed")
        if not self._started:
            self._start()
        pair = self._next_pair()
        if pair is None:
            if self._index == 0:
                raise RecordingError(f"{self.path}: holds no colour+depth pair within {self.max_pair_dt_s} s; "
                                     "record both streams")
            raise EndOfStream(f"{self.name}: end of recording after {self._index} frames")
        (cnum, tc, rgb), (dnum, _td, draw) = pair
        extra = {}
        if self._already_aligned:
            aligned = draw
        else:  # the safety layers deproject the wider unaligned depth (runtime.safety.gate.depth_points_base)
            extra["depth_unaligned"] = (raw_to_depth_m(draw, self.depth_scale_m), self.depth_K.copy(),
                                        self.T_color_depth.copy())
            aligned = align_depth_to_color(draw, self.depth_K, self.K, self.color_size, self.T_color_depth,
                                           self.depth_scale_m)
        i = self._index
        self._index += 1
        frame = Frame(
            rgb=rgb, depth_m=raw_to_depth_m(aligned, self.depth_scale_m), K=self.K.copy(), stamp_s=tc,
            depth_scale_m=self.depth_scale_m, index=i, source=self.name,
            extras={"color_frame_number": cnum, "depth_frame_number": dnum, "depth_raw": aligned,
                    "distortion_model": self.distortion_model, "distortion_coeffs": self.distortion_coeffs,
                    **extra},
        )
        if self.min_valid_depth > 0 and frame.valid_depth_fraction < self.min_valid_depth:
            raise FrameError(
                f"{self.path}: frame {i} (depth #{dnum}) has only {frame.valid_depth_fraction:.1%} valid depth "
                f"(need {self.min_valid_depth:.0%}): check the emitter and minimum range, or skip the frame"
            )
        return frame

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._started:
            while not self._queue.empty():
                self._queue.get_nowait()
            for sensor, _ in self._sensors:
                try:
                    sensor.stop()
                    sensor.close()
                except RuntimeError as exc:
                    log.debug("%s: stopping a sensor: %s", self.name, exc)
