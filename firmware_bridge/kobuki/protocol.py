"""The Kobuki serial protocol (kobuki_core's protocol appendix): packets `0xAA 0x55 | length | sub-payloads |
checksum` with checksum = XOR of length and payload, sub-payloads `id | length | data`, all fields LSB first."""

from __future__ import annotations

import struct
from dataclasses import dataclass

HEADER = b"\xaa\x55"
BAUDRATE = 115200
WHEELBASE_M = 0.230  # "bias": distance between the wheel centres, fixed at 230 mm
TICKS_PER_M = 11724.41658
# command ids
CMD_BASE_CONTROL = 1
# feedback ids
FB_BASIC_SENSOR_DATA = 1
FB_INERTIAL = 4
BASIC_SENSOR_DATA_LEN = 15
INERTIAL_LEN = 7


def checksum(body: bytes) -> int:
    """XOR of every byte after the two headers (the length byte and the payload)."""
    cs = 0
    for b in body:
        cs ^= b
    return cs


def packet(payload: bytes) -> bytes:
    """Frame a payload (one or more sub-payloads) into a packet."""
    if not 0 < len(payload) <= 255:
        raise ValueError(f"kobuki payload must be 1..255 bytes, got {len(payload)}")
    body = bytes([len(payload)]) + payload
    return HEADER + body + bytes([checksum(body)])


def velocity_to_speed_radius(linear_mps: float, angular_radps: float) -> tuple[int, int]:
    """Body velocity to Base Control (speed mm/s, radius mm) per the protocol's conversion table."""
    eps = 1e-4
    b_mm = WHEELBASE_M * 1000.0
    if abs(angular_radps) < eps:
        return _i16(linear_mps * 1000.0), 0
    if abs(linear_mps) < eps:
        return _i16(angular_radps * b_mm / 2.0), 1  # pure rotation: speed = w * b / 2, radius 1
    radius = linear_mps * 1000.0 / angular_radps
    if abs(radius) <= 1.0:
        return _i16(angular_radps * b_mm / 2.0), 1
    side = b_mm / 2.0 if radius > 1 else -b_mm / 2.0
    return _i16(linear_mps * 1000.0 * (radius + side) / radius), _i16(radius)


def speed_radius_to_velocity(speed_mm_s: int, radius_mm: int) -> tuple[float, float]:
    """Inverse of `velocity_to_speed_radius` (what the firmware does with a Base Control)."""
    half_b = WHEELBASE_M / 2.0
    speed = speed_mm_s / 1000.0
    if radius_mm == 0:
        return speed, 0.0
    if radius_mm == 1:
        return 0.0, speed / half_b
    if radius_mm == -1:
        return 0.0, -speed / half_b
    r = radius_mm / 1000.0
    side = half_b if radius_mm > 1 else -half_b
    v = speed * r / (r + side)
    return v, v / r


def _i16(x: float) -> int:
    return max(-32768, min(32767, int(round(x))))


def base_control(speed_mm_s: int, radius_mm: int) -> bytes:
    """Base Control sub-payload (id 1, length 4): int16 speed [mm/s], int16 radius [mm]."""
    return struct.pack("<BBhh", CMD_BASE_CONTROL, 4, speed_mm_s, radius_mm)


@dataclass(frozen=True)
class BasicSensorData:
    timestamp_ms: int
    bumper: int
    wheel_drop: int
    cliff: int
    left_encoder: int
    right_encoder: int
    left_pwm: int
    right_pwm: int
    button: int
    charger: int
    battery_dv: int  # 0.1 V
    overcurrent: int

    _FMT = "<HBBBHHbbBBBB"

    def encode(self) -> bytes:
        return bytes([FB_BASIC_SENSOR_DATA, BASIC_SENSOR_DATA_LEN]) + struct.pack(
            self._FMT, self.timestamp_ms & 0xFFFF, self.bumper, self.wheel_drop, self.cliff,
            self.left_encoder & 0xFFFF, self.right_encoder & 0xFFFF, self.left_pwm, self.right_pwm,
            self.button, self.charger, self.battery_dv, self.overcurrent,
        )  # fmt: skip

    @classmethod
    def decode(cls, data: bytes) -> BasicSensorData:
        return cls(*struct.unpack(cls._FMT, data))


@dataclass(frozen=True)
class Inertial:
    angle_cdeg: int  # heading, 0.01 degree
    rate_cdeg_s: int  # 0.01 degree/s

    def encode(self) -> bytes:
        return struct.pack("<BBhhBBB", FB_INERTIAL, INERTIAL_LEN, self.angle_cdeg, self.rate_cdeg_s, 0, 0, 0)

    @classmethod
    def decode(cls, data: bytes) -> Inertial:
        angle, rate, _, _, _ = struct.unpack("<hhBBB", data)
        return cls(angle, rate)


def subpayloads(payload: bytes) -> list[tuple[int, bytes]]:
    """Split a payload into (id, data); raises ValueError when a length runs past the end."""
    out = []
    i = 0
    while i < len(payload):
        if i + 2 > len(payload):
            raise ValueError("truncated sub-payload header")
        sid, n = payload[i], payload[i + 1]
        if i + 2 + n > len(payload):
            raise ValueError(f"sub-payload {sid} length {n} runs past the payload")
        out.append((sid, payload[i + 2 : i + 2 + n]))
        i += 2 + n
    return out


class StreamParser:
    """Resynchronising packet parser: finds 0xAA 0x55, checks length and checksum, skips garbage byte by byte."""

    MIN_LEN = 3  # shortest payload: one sub-payload with 1 data byte

    def __init__(self) -> None:
        self._buf = bytearray()
        self.packets = 0
        self.bad_checksum = 0
        self.bad_length = 0
        self.skipped_bytes = 0

    def feed(self, data: bytes) -> list[bytes]:
        """Add bytes; return the payloads of the complete, valid packets found."""
        self._buf.extend(data)
        out: list[bytes] = []
        buf = self._buf
        while True:
            start = buf.find(HEADER)
            if start < 0:
                keep = 1 if buf[-1:] == b"\xaa" else 0
                self.skipped_bytes += len(buf) - keep
                del buf[: len(buf) - keep]
                break
            if start:
                self.skipped_bytes += start
                del buf[:start]
            if len(buf) < 3:
                break
            n = buf[2]
            if n < self.MIN_LEN:
                self.bad_length += 1
                del buf[:1]
                continue
            if len(buf) < 4 + n:
                break
            body = bytes(buf[2 : 3 + n])
            if checksum(body) != buf[3 + n]:
                self.bad_checksum += 1
                del buf[:1]  # the real header may sit inside what we took for a packet
                continue
            out.append(body[1:])
            self.packets += 1
            del buf[: 4 + n]
        return out
