"""`KobukiBase`: the Kobuki backend over pyserial (115200 8N1, exclusive open). A reader thread parses the 50 Hz
feedback (Basic Sensor Data: wrapping encoder ticks, bumper/cliff/wheel-drop; Inertial: gyro heading). The Kobuki
firmware has no command timeout, so the host-side deadman of the shared control loop is the only one."""

from __future__ import annotations

import logging
import math
import threading
import time

import serial

from firmware_bridge.base import MotionBase
from firmware_bridge.errors import LinkError
from firmware_bridge.kobuki import protocol as kp
from firmware_bridge.limits import BaseLimits
from firmware_bridge.types import Feedback
from firmware_bridge.wire import RateLimitedLog, write_all

log = logging.getLogger(__name__)


def _wrap16(delta: int) -> int:
    return ((delta + 32768) % 65536) - 32768


class KobukiBase(MotionBase):
    """Kobuki over serial. Distance from the wheel encoders, heading from the factory-calibrated gyro (the base's
    own; `heading_source` base_rate or gyro), or from encoder differencing over `track_m` with `wheels`."""

    backend_name = "kobuki"

    def __init__(self, port: str = "/dev/kobuki", limits: str | BaseLimits = "kobuki") -> None:
        super().__init__(limits)
        self.port = port
        self._serial: serial.Serial | None = None
        self._parser = kp.StreamParser()
        self._lock = threading.Lock()
        self._reader: threading.Thread | None = None
        self._reading = False
        self._rx_fault: str | None = None
        self._enc: tuple[int, int] | None = None
        self._heading_raw: int | None = None
        self._stamp = -math.inf
        self._ts_ms: int | None = None
        self._distance = 0.0
        self._yaw = 0.0  # the gyro's (the base's own) heading
        self._yaw_wheels = 0.0  # the documented fallback: encoder differencing over track_m
        self._rx_log = RateLimitedLog(log)
        self._x = 0.0
        self._y = 0.0
        self._linear = 0.0
        self._angular = 0.0
        self._sensors: kp.BasicSensorData | None = None

    def _open(self) -> None:
        try:
            self._serial = serial.Serial(
                self.port, kp.BAUDRATE, bytesize=8, parity="N", stopbits=1, timeout=0.02, write_timeout=0.05,
                exclusive=True,
            )  # fmt: skip
        except (serial.SerialException, OSError) as exc:
            raise LinkError(
                f"kobuki: cannot open {self.port!r}: {exc}; check the cable, the udev name and that no other "
                "program holds the port (it is opened exclusively)"
            ) from exc
        self._reading = True
        self._reader = threading.Thread(target=self._read_loop, name="kobuki-rx", daemon=True)
        self._reader.start()

    def _close(self) -> None:
        self._reading = False
        if self._reader is not None:
            self._reader.join(timeout=1.0)
        if self._serial is not None:
            try:
                self._serial.close()
            except Exception as exc:  # closing must not raise
                log.debug("serial close: %s", exc)
            self._serial = None

    def _enable(self) -> None:
        """Kobuki has no command mode."""

    def _clear_errors(self) -> None:
        """Kobuki has no error-clear command."""

    def _write_velocity(self, linear_mps: float, angular_radps: float) -> None:
        if self._serial is None:
            raise LinkError("kobuki: the serial port is closed")
        speed, radius = kp.velocity_to_speed_radius(linear_mps, angular_radps)
        write_all(self._serial.fd, kp.packet(kp.base_control(speed, radius)), 0.05, "kobuki: serial")

    def _link_fault(self) -> str | None:
        return self._rx_fault

    def _clear_link_fault(self) -> None:
        if self._reader is not None and self._reader.is_alive():
            self._rx_fault = None

    def _read_loop(self) -> None:
        assert self._serial is not None
        while self._reading:
            try:
                data = self._serial.read(max(1, min(self._serial.in_waiting, 4096)))
            except (serial.SerialException, OSError, TypeError) as exc:
                if self._reading:
                    self._rx_fault = f"kobuki: serial read failed (unplugged?): {exc}"
                    self.health.last_error = self._rx_fault
                    self._rx_log(self._rx_fault)
                return
            if not data:
                continue
            before = self._parser.bad_checksum + self._parser.bad_length
            for payload in self._parser.feed(data):
                self._on_payload(payload)
            self.health.bad_frames += self._parser.bad_checksum + self._parser.bad_length - before

    def _on_payload(self, payload: bytes) -> None:
        try:
            parts = kp.subpayloads(payload)
        except ValueError:
            self.health.bad_frames += 1
            return
        now = time.monotonic()
        basic = inertial = None
        for sid, data in parts:
            try:
                if sid == kp.FB_BASIC_SENSOR_DATA and len(data) == kp.BASIC_SENSOR_DATA_LEN:
                    basic = kp.BasicSensorData.decode(data)
                elif sid == kp.FB_INERTIAL and len(data) == kp.INERTIAL_LEN:
                    inertial = kp.Inertial.decode(data)
                elif sid in (kp.FB_BASIC_SENSOR_DATA, kp.FB_INERTIAL):
                    self.health.bad_frames += 1
                else:
                    self.health.unknown_frames += 1
            except Exception:
                self.health.bad_frames += 1
        if basic is None and inertial is None:
            return
        self.health.frames_rx += 1
        self._note_arrival(now)
        with self._lock:
            if inertial is not None:
                if self._heading_raw is not None:
                    d = inertial.angle_cdeg - self._heading_raw
                    d = ((d + 18000) % 36000) - 18000  # heading wraps at +-180 degrees
                    self._yaw += math.radians(d / 100.0)
                self._heading_raw = inertial.angle_cdeg
                self._angular = math.radians(inertial.rate_cdeg_s / 100.0)
            if basic is not None:
                if self._enc is not None and self._ts_ms is not None:
                    dl = _wrap16(basic.left_encoder - self._enc[0]) / kp.TICKS_PER_M
                    dr = _wrap16(basic.right_encoder - self._enc[1]) / kp.TICKS_PER_M
                    d = 0.5 * (dl + dr)
                    self._yaw_wheels += (dr - dl) / self.limits.track_m
                    dt = ((basic.timestamp_ms - self._ts_ms) & 0xFFFF) / 1000.0
                    self._linear = d / dt if dt > 0 else self._linear
                    yaw = self._heading()
                    self._x += d * math.cos(yaw)
                    self._y += d * math.sin(yaw)
                    self._distance += d
                self._enc = (basic.left_encoder, basic.right_encoder)
                self._ts_ms = basic.timestamp_ms
                self._sensors = basic
                self._stamp = now

    def _heading(self) -> float:
        return self._yaw_wheels if self.limits.heading_source == "wheels" else self._yaw

    def _feedback(self) -> Feedback | None:
        with self._lock:
            s = self._sensors
            if s is None or self._heading_raw is None:
                return None
            return Feedback(
                stamp_s=self._stamp,
                distance_m=self._distance,
                yaw_rad=self._heading(),
                x_m=self._x,
                y_m=self._y,
                linear_mps=self._linear,
                angular_radps=self._angular,
                mode="serial",
                bumper=s.bumper != 0,
                hazard=(s.cliff != 0) or (s.wheel_drop != 0),
                battery_v=s.battery_dv / 10.0,
                error_code=s.overcurrent,
                ready=True,
                heading_source="wheels" if self.limits.heading_source == "wheels" else "base_rate",
            )
