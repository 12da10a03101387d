"""The Slamtec RPLidar serial protocol (A1/A2 "standard scan"), from the vendor's interface protocol document.

Host -> lidar: a request is `0xA5 <cmd>` (the commands used here carry no payload). Lidar -> host: a response starts
with a 7-byte descriptor `0xA5 0x5A <len:30 bits | mode:2 bits, little-endian u32> <data type>`, then the data: once
(mode 0) or repeated until STOP (mode 1, the scan). A standard scan node is 5 bytes:

    byte 0: quality (6 bits) << 2 | !S << 1 | S      S = 1 on the first node of a new revolution
    byte 1: angle_q6 bits 0..6 << 1 | C              C = 1 always (the check bit)
    byte 2: angle_q6 bits 7..14                      angle in degrees = angle_q6 / 64, clockwise seen from above
    byte 3-4: distance_q2, little-endian             distance in mm = distance_q2 / 4; 0 = no return

A byte stream that breaks these rules (S == !S, C == 0, an angle of 360 degrees or more) is out of step; the parser
drops one byte and tries again. The two check bits pass one misaligned window in four, so a node whose angle jumps
against the rotation to the next node (back by more than `MAX_BACK_DEG`, ahead by more than `MAX_JUMP_DEG`, unless
the next starts a revolution) is out of step too: a node is taken once the one after it confirms the alignment.
A revolution is handed out only when its angles cover the circle (no gap over `MAX_GAP_DEG`): a lidar that stopped
or restarted mid-turn leaves a partial one, which a safety check must not take for a full circle.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

SYNC = 0xA5
SYNC2 = 0x5A
CMD_STOP = 0x25
CMD_RESET = 0x40
CMD_SCAN = 0x20
CMD_GET_INFO = 0x50
CMD_GET_HEALTH = 0x52
TYPE_INFO = 0x04
TYPE_HEALTH = 0x06
TYPE_SCAN = 0x81
NODE_BYTES = 5
HEALTH_NAMES = {0: "good", 1: "warning", 2: "error"}
MAX_BACK_DEG = 2.0
MAX_JUMP_DEG = 20.0
MAX_GAP_DEG = 20.0


def request(cmd: int) -> bytes:
    """A payload-free request."""
    return bytes((SYNC, cmd))


def parse_descriptor(raw: bytes) -> tuple[int, int, int]:
    """(data length, send mode, data type) of a 7-byte response descriptor; ValueError when it is not one."""
    if len(raw) != 7 or raw[0] != SYNC or raw[1] != SYNC2:
        raise ValueError(f"not a response descriptor: {raw.hex(' ')}")
    word = struct.unpack("<I", raw[2:6])[0]
    return word & 0x3FFFFFFF, word >> 30, raw[6]


@dataclass(frozen=True)
class DeviceInfo:
    """GET_INFO's answer."""

    model: int
    firmware: str
    hardware: int
    serial: str


def parse_info(data: bytes) -> DeviceInfo:
    if len(data) != 20:
        raise ValueError(f"GET_INFO data must be 20 bytes, got {len(data)}")
    return DeviceInfo(data[0], f"{data[2]}.{data[1]:02d}", data[3], data[4:].hex().upper())


def parse_health(data: bytes) -> tuple[str, int]:
    """(status name, error code) of GET_HEALTH's answer."""
    if len(data) != 3:
        raise ValueError(f"GET_HEALTH data must be 3 bytes, got {len(data)}")
    return HEALTH_NAMES.get(data[0], f"unknown({data[0]})"), data[1] | data[2] << 8


def node_ok(node: bytes | bytearray) -> bool:
    """The two in-band checks of a scan node: S and !S differ, and the check bit is set."""
    return ((node[0] & 1) != ((node[0] >> 1) & 1)) and (node[1] & 1) == 1 and _angle_q6(node) < 360 * 64


def _angle_q6(node: bytes | bytearray) -> int:
    return (node[1] >> 1) | (node[2] << 7)


class ScanParser:
    """Turns a standard-scan byte stream into revolutions: `feed(bytes)` returns the revolutions it completed, each
    (angles_rad counter-clockwise, ranges_m, quality). Out-of-step bytes are counted in `bad_bytes` and skipped,
    revolutions that do not cover the circle in `partial_scans`."""

    def __init__(self, min_points: int = 10) -> None:
        self.min_points = min_points
        self.bad_bytes = 0
        self.nodes = 0
        self.partial_scans = 0
        self._buf = bytearray()
        self._angles: list[float] = []
        self._ranges: list[float] = []
        self._quality: list[int] = []
        self._started = False  # the first revolution starts at the first S node; anything before it is partial

    def feed(self, data: bytes) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        self._buf.extend(data)
        out = []
        buf, i, n = self._buf, 0, len(self._buf)
        while n - i >= 2 * NODE_BYTES:  # a node is taken once the one after it confirms the alignment
            node, after = buf[i : i + NODE_BYTES], buf[i + NODE_BYTES : i + 2 * NODE_BYTES]
            if not (node_ok(node) and node_ok(after) and self._follows(node, after)):
                self.bad_bytes += 1
                i += 1
                continue
            start = bool(node[0] & 1)
            deg = _angle_q6(node) / 64.0
            i += NODE_BYTES
            self.nodes += 1
            if start:
                if self._started and self._full_circle():
                    out.append(self._take())
                else:
                    self.partial_scans += int(self._started)
                    self._clear()
                self._started = True
            if not self._started:
                continue
            self._angles.append(-math.radians(deg))  # the lidar turns clockwise: REP 103 is the mirror
            self._ranges.append(((node[3] | node[4] << 8) / 4.0) / 1000.0)
            self._quality.append(node[0] >> 2)
        del buf[:i]
        return out

    @staticmethod
    def _follows(node: bytes | bytearray, after: bytes | bytearray) -> bool:
        """`after` can be the node after `node`: a new revolution, or an angle a little further on."""
        step_deg = ((_angle_q6(after) - _angle_q6(node)) / 64.0 + 180.0) % 360.0 - 180.0  # 359.9 -> 0.1 is +0.2
        return bool(after[0] & 1) or -MAX_BACK_DEG <= step_deg <= MAX_JUMP_DEG

    def _full_circle(self) -> bool:
        if len(self._angles) < self.min_points:
            return False
        deg = np.sort(np.degrees(-np.asarray(self._angles)) % 360.0)
        gaps = np.diff(np.concatenate([deg, [deg[0] + 360.0]]))
        return float(gaps.max()) <= MAX_GAP_DEG

    def _take(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rev = (np.asarray(self._angles, np.float64), np.asarray(self._ranges, np.float64),
               np.asarray(self._quality, np.uint8))
        self._clear()
        return rev

    def _clear(self) -> None:
        self._angles, self._ranges, self._quality = [], [], []
