"""A simulated Slamtec RPLidar A1 on a pty: answers GET_INFO, GET_HEALTH, SCAN, STOP and RESET and streams standard
scan nodes at the lidar's rate, so the host's real driver (`runtime.sensors.lidar.RPLidar`) reads it over pyserial.

The ranges come from `ranges_fn(angles_rad)` (counter-clockwise angles in the lidar frame -> metres, 0 = no echo):
the pybullet world's ray casts (`sim/lidar.py`) or any function in a test. Range noise (`noise_m`, Gaussian) and
dropouts (`dropout`, the fraction of echoes lost) are added here, as the lidar would. The node bytes are written
here from the vendor's layout, independently of the host's parser, so the two check each other.

Faults a test can cause: `spinning = False` (the motor stops: no nodes), `health = (2, code)`, `send_raw(bytes)`
(garbage on the line), `disconnect()` (the cable: the pty's master end closes).
"""

from __future__ import annotations

import errno
import math
import os
import select
import struct
import threading
import time
from collections.abc import Callable

import numpy as np

from firmware_bridge.sim.pty_pair import close_fds, open_raw_pty

SERIAL_BYTES = bytes(range(0x10, 0x20))


def node_bytes(angle_deg_cw: float, distance_m: float, quality: int, start: bool) -> bytes:
    """One 5-byte standard scan node: quality|!S|S, angle_q6 low 7 bits|C, angle_q6 high 8 bits, distance_q2 LE."""
    angle_q6 = int(round((angle_deg_cw % 360.0) * 64.0)) % (360 * 64)
    dist_q2 = min(int(round(distance_m * 4000.0)), 0xFFFF) if distance_m > 0 else 0
    s = 1 if start else 0
    return struct.pack("<BBBH", (quality & 0x3F) << 2 | (s ^ 1) << 1 | s, (angle_q6 & 0x7F) << 1 | 1, angle_q6 >> 7,
                       dist_q2)


def _descriptor(length: int, mode: int, data_type: int) -> bytes:
    return b"\xa5\x5a" + struct.pack("<I", length | mode << 30) + bytes((data_type,))


class SimRPLidar:
    """The lidar side of a pty pair; give `port` to the host. `start()` / `stop()` (or a context manager)."""

    def __init__(self, ranges_fn: Callable[[np.ndarray], np.ndarray], rate_hz: float = 10.0, points: int = 360,
                 noise_m: float = 0.01, dropout: float = 0.02, range_max_m: float = 12.0, seed: int = 0) -> None:
        self.ranges_fn, self.rate_hz, self.points = ranges_fn, rate_hz, points
        self.noise_m, self.dropout, self.range_max_m = noise_m, dropout, range_max_m
        self.rng = np.random.default_rng(seed)
        self.health = (0, 0)
        self.spinning = True
        self.scanning = False
        self.revolutions = 0
        self.requests: list[int] = []
        self._master: int | None = None
        self._slave: int | None = None
        self.port = ""
        self._lock = threading.Lock()
        self._running = False
        self._thread: threading.Thread | None = None

    def start(self) -> SimRPLidar:
        self._master, self._slave, self.port = open_raw_pty()
        self._running = True
        self._thread = threading.Thread(target=self._run, name="sim-rplidar", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._close()

    def __enter__(self) -> SimRPLidar:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def disconnect(self) -> None:
        """The cable is pulled: both pty ends close, the host's reads fail."""
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._close()

    def _close(self) -> None:
        with self._lock:
            close_fds(self._master, self._slave)
            self._master = self._slave = None

    def send_raw(self, data: bytes) -> None:
        self._write(data)

    def _write(self, data: bytes) -> None:
        with self._lock:
            if self._master is None:
                return
            view = memoryview(data)
            deadline = time.monotonic() + 0.5
            while view and time.monotonic() < deadline:
                try:
                    n = os.write(self._master, view)
                    view = view[n:]
                except BlockingIOError:
                    time.sleep(0.001)
                except OSError:
                    return

    # --- the firmware loop ---------------------------------------------------------------------------------------
    def _run(self) -> None:
        buf = bytearray()
        period_s = 1.0 / self.rate_hz
        chunks = 10  # a revolution goes out in pieces, as the nodes would over the rotation
        next_s = time.monotonic()
        chunk = 0
        scan = np.zeros(0)
        while self._running:
            wait_s = max(0.0, next_s - time.monotonic())
            try:
                r, _, _ = select.select([self._master], [], [], wait_s)
            except (OSError, ValueError, TypeError):
                return
            if r:
                try:
                    buf.extend(os.read(self._master, 4096))
                except BlockingIOError:
                    pass
                except OSError as exc:
                    if exc.errno != errno.EIO:  # EIO: no host has the port open
                        return
                    time.sleep(0.01)
                self._requests(buf)
            if time.monotonic() < next_s:
                continue
            next_s += period_s / chunks
            if not (self.scanning and self.spinning):
                chunk, scan = 0, np.zeros(0)
                next_s = max(next_s, time.monotonic())
                continue
            if chunk == 0:
                scan = self._angles()
            per = math.ceil(len(scan) / chunks)
            part = scan[chunk * per : (chunk + 1) * per]  # cast when sent: a turning robot's scan is skewed, as real
            self._write(self._nodes(part, first=chunk == 0))
            chunk = (chunk + 1) % chunks
            if chunk == 0:
                self.revolutions += 1

    def _requests(self, buf: bytearray) -> None:
        while len(buf) >= 2:
            if buf[0] != 0xA5:
                del buf[0]
                continue
            cmd = buf[1]
            del buf[:2]
            self.requests.append(cmd)
            if cmd == 0x50:  # GET_INFO: model, firmware minor, major, hardware, serial
                self._write(_descriptor(20, 0, 0x04) + bytes((0x18, 29, 1, 7)) + SERIAL_BYTES)
            elif cmd == 0x52:
                status, code = self.health
                self._write(_descriptor(3, 0, 0x06) + struct.pack("<BH", status, code))
            elif cmd == 0x20:
                self.scanning = True
                self._write(_descriptor(5, 1, 0x81))
            elif cmd in (0x25, 0x40):  # STOP, RESET
                self.scanning = False

    def _angles(self) -> np.ndarray:
        """One revolution's bearings, clockwise degrees from a random start within the first step."""
        step = 360.0 / self.points
        return (np.arange(self.points) * step + self.rng.uniform(0, step)) % 360.0

    def _nodes(self, cw_deg: np.ndarray, first: bool) -> bytes:
        if cw_deg.size == 0:
            return b""
        ranges = np.asarray(self.ranges_fn(-np.radians(cw_deg)), dtype=np.float64)
        ranges = ranges + self.rng.normal(0.0, self.noise_m, ranges.shape)
        lost = (self.rng.random(ranges.shape) < self.dropout) | ~(ranges > 0.15) | (ranges > self.range_max_m)
        ranges = np.where(lost, 0.0, ranges)
        quality = np.where(lost, 0, 47)
        return b"".join(node_bytes(float(a), float(d), int(q), first and i == 0)
                        for i, (a, d, q) in enumerate(zip(cw_deg, ranges, quality)))
