"""`RealSenseCamera`: a live D435/D435i as a FrameSource (colour + depth aligned to colour, background reader).

Depth scale comes from the device and intrinsics from the colour stream profile (never hard-coded). The pipeline runs
in a `BackgroundReader`, which reconnects after `reconnect_after_s` without frames and, given `prepare`, makes the
newest frame's model input at idle CPU priority before the loop asks for it. pyrealsense2 is imported only
here, when a camera is opened, so the product imports without it.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import numpy as np

from runtime.errors import FrameError
from runtime.frames.depth_units import raw_to_depth_m
from runtime.frames.frame import Frame
from runtime.sources._realsense import extrinsics_T, import_rs, intrinsics_K
from runtime.sources.background import BackgroundReader
from runtime.sources.source import FrameSource

log = logging.getLogger(__name__)


class NoCameraError(FrameError):
    """No RealSense device is connected (or the requested serial is not among them)."""


class RealSenseCamera(FrameSource):
    """Live colour (default 640x480@30 rgb8) and depth (640x480 or 848x480 z16), depth aligned to colour."""

    def __init__(
        self,
        width: int = 640,
        height: int = 480,
        fps: int = 30,
        depth_width: int = 640,
        depth_height: int = 480,
        serial: str | None = None,
        reconnect_after_s: float = 2.0,
        prepare: Callable[[Frame], object] | None = None,
    ) -> None:
        self._rs = rs = import_rs()
        self.width, self.height, self.fps = width, height, fps
        self.depth_size = (depth_width, depth_height)
        devices = list(rs.context().query_devices())
        serials = [d.get_info(rs.camera_info.serial_number) for d in devices]
        if not devices:
            raise NoCameraError(
                "realsense: no RealSense camera found (0 devices); plug a D435/D435i into a USB3 port, check "
                "`rs-enumerate-devices`, or replay a recording with `--source FILE`"
            )
        if serial is not None and serial not in serials:
            raise NoCameraError(f"realsense: no camera with serial {serial}; connected: {', '.join(serials)}: set "
                                f"the serial of one of them in the robot file's [camera] section")
        self.serial = serial or serials[0]
        self.name = f"realsense:{self.serial}"
        self._pipe = None
        self._start()
        self._index = 0
        self._reader = BackgroundReader(self.name, self._grab, self._restart, reconnect_after_s=reconnect_after_s,
                                        prepare=prepare)

    def _start(self) -> None:
        rs = self._rs
        cfg = rs.config()
        cfg.enable_device(self.serial)
        cfg.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        cfg.enable_stream(rs.stream.depth, self.depth_size[0], self.depth_size[1], rs.format.z16, self.fps)
        pipe = rs.pipeline()
        try:
            profile = pipe.start(cfg)
        except RuntimeError as exc:
            raise FrameError(
                f"{self.name}: cannot start colour {self.width}x{self.height} + depth {self.depth_size[0]}x"
                f"{self.depth_size[1]} @ {self.fps} fps ({exc}); choose a mode the camera supports"
            ) from exc
        self.depth_scale_m = float(profile.get_device().first_depth_sensor().get_depth_scale())
        intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self.K = intrinsics_K(intr)
        self.distortion_model = str(intr.model).split(".")[-1]
        self.distortion_coeffs = [float(c) for c in intr.coeffs]
        depth_p = profile.get_stream(rs.stream.depth).as_video_stream_profile()
        color_p = profile.get_stream(rs.stream.color).as_video_stream_profile()
        self.depth_K = intrinsics_K(depth_p.get_intrinsics())  # the safety layers use the wider unaligned depth
        self.T_color_depth = extrinsics_T(depth_p.get_extrinsics_to(color_p))
        self._align = rs.align(rs.stream.color)
        self._pipe = pipe

    def _restart(self) -> None:
        try:
            if self._pipe is not None:
                self._pipe.stop()
        except RuntimeError:
            pass
        self._pipe = None
        self._start()

    def _grab(self, timeout_s: float) -> Frame | None:
        if self._pipe is None:
            return None
        ok, frames = self._pipe.try_wait_for_frames(int(timeout_s * 1000))
        if not ok:
            return None
        host_s = time.time()
        host_monotonic_s = time.monotonic()  # the clock the base's odometry is stamped in
        unaligned = frames.get_depth_frame()
        wide = np.array(np.asanyarray(unaligned.get_data()), copy=True) if unaligned else None
        frames = self._align.process(frames)
        color, depth = frames.get_color_frame(), frames.get_depth_frame()
        if not color or not depth:
            return None
        rgb = np.array(np.asanyarray(color.get_data()), copy=True)
        raw = np.array(np.asanyarray(depth.get_data()), copy=True)
        i = self._index
        self._index += 1
        return Frame(
            rgb=rgb, depth_m=raw_to_depth_m(raw, self.depth_scale_m), K=self.K.copy(), stamp_s=host_s,
            depth_scale_m=self.depth_scale_m, index=i, source=self.name,
            extras={"device_stamp_s": color.get_timestamp() / 1000.0, "host_monotonic_s": host_monotonic_s,
                    "timestamp_domain": str(color.get_frame_timestamp_domain()),
                    "distortion_model": self.distortion_model, "distortion_coeffs": self.distortion_coeffs,
                    **({} if wide is None else {"depth_unaligned": (raw_to_depth_m(wide, self.depth_scale_m),
                                                                    self.depth_K.copy(), self.T_color_depth.copy())})},
        )

    def read(self, timeout_s: float = 1.0) -> Frame:
        return self._reader.read(timeout_s)

    def close(self) -> None:
        reader = getattr(self, "_reader", None)
        if reader is not None:
            reader.close()
        if self._pipe is not None:
            try:
                self._pipe.stop()
            except RuntimeError:
                pass
            self._pipe = None
