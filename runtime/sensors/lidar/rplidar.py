"""`RPLidar`: a Slamtec RPLidar A1/A2 over serial, scans on a reader thread, read with a timeout and a maximum age.

Why our own driver: the PyPI packages for the protocol are unmaintained (`rplidar-roboticia` 0.9.5 and `rplidar`
from 2017, `pyrplidar` from 2019) or built for CircuitPython boards (`adafruit-circuitpython-rplidar`: a motor pin
through Blinka, blocking generators, no notion of a scan's age). The protocol is small and documented
(`protocol.py`); what the safety layers need on top is lerobot's reader contract: `read(timeout_s)` waits for a newer
scan or raises `LidarTimeout`, `read_latest(max_age_s)` raises `LidarStale` instead of handing out an old scan, and a
port that fails latches a `LidarError` that every later read raises. Nothing the lidar sends can crash the reader:
out-of-step bytes are counted and skipped.

Start-up: STOP, drain, GET_INFO, GET_HEALTH (status "error" refuses with the error code; the fix is a RESET or a power
cycle), motor on (A1/A2: DTR low; the USB adapter drives the motor enable from it), SCAN, check the descriptor.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import serial

from runtime.sensors.lidar import protocol as rp
from runtime.sensors.lidar.scan import LidarError, LidarScan, LidarStale, LidarTimeout

log = logging.getLogger(__name__)

MODELS = {"a1": 115200, "a2": 115200}  # the models whose motor is switched by DTR and that speak the standard scan


class RPLidar:
    """One RPLidar on `port`; `start()` then `read(...)` / `read_latest(...)`, `close()` (also a context manager)."""

    def __init__(self, port: str, model: str = "a1", baudrate: int = 0, timeout_s: float = 1.0,
                 open_port: Callable[..., Any] = serial.Serial, clock: Callable[[], float] = time.monotonic) -> None:
        if model not in MODELS:
            raise LidarError(f"lidar model {model!r} is not supported; [lidar] model must be one of {sorted(MODELS)}")
        self.port, self.model = port, model
        self.baudrate = baudrate or MODELS[model]
        self.timeout_s = timeout_s
        self.clock = clock
        self._open_port = open_port
        self._serial: Any = None
        self._parser = rp.ScanParser()
        self._cond = threading.Condition()
        self._latest: LidarScan | None = None
        self._fault: LidarError | None = None
        self._running = False
        self._thread: threading.Thread | None = None
        self.info: rp.DeviceInfo | None = None
        self.health: tuple[str, int] | None = None
        self.scans = 0

    @property
    def bad_bytes(self) -> int:
        return self._parser.bad_bytes

    # --- start / stop --------------------------------------------------------------------------------------------
    def start(self) -> RPLidar:
        try:
            self._serial = self._open_port(self.port, self.baudrate, timeout=0.05, write_timeout=1.0, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LidarError(f"lidar port {self.port}: cannot open ({exc}); check [lidar] port and the cable") from None
        try:
            self._write(rp.request(rp.CMD_STOP))
            time.sleep(0.01)
            self._serial.reset_input_buffer()
            length, _, kind, data = self._ask(rp.CMD_GET_INFO, rp.TYPE_INFO)
            self.info = rp.parse_info(data)
            _, _, _, data = self._ask(rp.CMD_GET_HEALTH, rp.TYPE_HEALTH)
            self.health = rp.parse_health(data)
            if self.health[0] == "error":
                raise LidarError(f"lidar on {self.port} reports health 'error' (code 0x{self.health[1]:04x}); power "
                                 "cycle it (or send RESET) and check the motor is free to turn")
            self._motor(on=True)
            self._write(rp.request(rp.CMD_SCAN))
            length, mode, kind = self._descriptor()
            if (length, mode, kind) != (rp.NODE_BYTES, 1, rp.TYPE_SCAN):
                raise LidarError(f"lidar on {self.port}: SCAN answered with length {length}, mode {mode}, type "
                                 f"0x{kind:02x}; is this an RPLidar {self.model.upper()} (check [lidar] model)?")
        except BaseException:
            self._close_port()
            raise
        self._running = True
        self._thread = threading.Thread(target=self._run, name="rplidar", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        if self._serial is not None:
            try:
                self._write(rp.request(rp.CMD_STOP))
                self._motor(on=False)
            except LidarError:
                pass
        self._close_port()

    def __enter__(self) -> RPLidar:
        return self.start() if self._thread is None else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _motor(self, on: bool) -> None:
        """A1/A2: the adapter's motor enable follows DTR, low = on. A port without modem lines (a pty, some USB
        converters) refuses the ioctl; the motor is then powered some other way, and a lidar that does not spin
        shows as stale scans."""
        try:
            self._serial.dtr = not on
        except OSError as exc:
            log.debug("lidar port %s has no DTR line (%s); motor control skipped", self.port, exc)

    def _close_port(self) -> None:
        try:
            if self._serial is not None:
                self._serial.close()
        except (serial.SerialException, OSError):
            pass

    # --- request / response --------------------------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        try:
            self._serial.write(data)
        except (serial.SerialException, OSError) as exc:
            raise LidarError(f"lidar port {self.port}: write failed ({exc}); check the cable") from None

    def _read_exact(self, n: int, what: str) -> bytes:
        deadline = self.clock() + self.timeout_s
        out = bytearray()
        while len(out) < n:
            if self.clock() > deadline:
                raise LidarTimeout(f"lidar on {self.port}: no answer to {what} within {self.timeout_s:.1f} s (got "
                                   f"{len(out)} of {n} bytes); check the port, the baud rate ({self.baudrate}) and "
                                   "that the lidar is powered")
            try:
                out.extend(self._serial.read(n - len(out)))
            except (serial.SerialException, OSError) as exc:
                raise LidarError(f"lidar port {self.port}: read failed ({exc}); check the cable") from None
        return bytes(out)

    def _descriptor(self) -> tuple[int, int, int]:
        raw = self._read_exact(7, "a request")
        try:
            return rp.parse_descriptor(raw)
        except ValueError as exc:
            raise LidarError(f"lidar on {self.port}: {exc}; is an RPLidar on this port at {self.baudrate} baud?") \
                from None

    def _ask(self, cmd: int, data_type: int) -> tuple[int, int, int, bytes]:
        self._write(rp.request(cmd))
        length, mode, kind = self._descriptor()
        if kind != data_type or mode != 0 or length > 64:
            raise LidarError(f"lidar on {self.port}: request 0x{cmd:02x} answered with type 0x{kind:02x}, mode "
                             f"{mode}, length {length}; expected type 0x{data_type:02x}")
        data = self._read_exact(length, f"request 0x{cmd:02x}")
        try:
            rp.parse_info(data) if data_type == rp.TYPE_INFO else rp.parse_health(data)
        except ValueError as exc:
            raise LidarError(f"lidar on {self.port}: {exc}") from None
        return length, mode, kind, data

    # --- the reader thread ---------------------------------------------------------------------------------------
    def _run(self) -> None:
        while self._running:
            try:
                data = self._serial.read(max(self._serial.in_waiting, rp.NODE_BYTES))
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                self._latch(LidarError(f"lidar port {self.port}: disconnected ({exc}); check the cable and restart; "
                                       "the base does not move on this lidar"))
                return
            if not data:
                continue
            for angles, ranges, quality in self._parser.feed(data):
                scan = LidarScan(self.clock(), angles, ranges, quality)
                with self._cond:
                    self._latest = scan
                    self.scans += 1
                    self._cond.notify_all()

    def _latch(self, error: LidarError) -> None:
        log.error("%s", error)
        with self._cond:
            self._fault = error
            self._cond.notify_all()

    # --- readers -------------------------------------------------------------------------------------------------
    def read(self, timeout_s: float, after_s: float | None = None) -> LidarScan:
        """The first scan that ended after `after_s` (default: the newest one's end, i.e. the next scan)."""
        deadline = self.clock() + timeout_s
        with self._cond:
            since = after_s if after_s is not None else (self._latest.stamp_s if self._latest else -1.0)
            while True:
                if self._fault is not None:
                    raise self._fault
                if self._latest is not None and self._latest.stamp_s > since:
                    return self._latest
                left = deadline - self.clock()
                if left <= 0:
                    raise LidarTimeout(f"lidar on {self.port}: no scan within {timeout_s:.2f} s; is it spinning?")
                self._cond.wait(left)

    def read_latest(self, max_age_s: float) -> LidarScan:
        """The newest scan, if it ended less than `max_age_s` ago; else `LidarStale` (never an old scan)."""
        with self._cond:
            if self._fault is not None:
                raise self._fault
            scan = self._latest
        if scan is None:
            raise LidarStale(f"lidar on {self.port}: no scan yet")
        age_s = self.clock() - scan.stamp_s
        if age_s > max_age_s:
            raise LidarStale(f"lidar on {self.port}: newest scan is {age_s * 1e3:.0f} ms old (bound "
                             f"{max_age_s * 1e3:.0f} ms): it stopped spinning or sending")
        return scan
