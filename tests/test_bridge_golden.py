"""Golden bytes: every AgileX V2 frame against ugv_sdk's `agilex_protocol_v2.h` struct layouts (big-endian
struct16_t/struct32_t, packed), every Kobuki packet against the protocol appendix tables, both built with
`struct.pack` from the documented layouts, never from our encoder."""

from __future__ import annotations

import math
import random
import struct

import can
import pytest

from firmware_bridge.agilex import codec
from firmware_bridge.kobuki import protocol as kp


def _xor(data: bytes) -> int:
    cs = 0
    for b in data:
        cs ^= b
    return cs


# --- AgileX V2 (ugv_sdk MotionCommandFrame: 4 x struct16_t {high_byte, low_byte}; values x1000) ------------------
@pytest.mark.parametrize("v,w", [(0.5, -0.3), (-1.2, 2.5), (0.0, 0.0), (0.001, -0.001)])
def test_motion_command_0x111_matches_ugv_sdk_layout(v: float, w: float) -> None:
    msg = codec.motion_command(v, w)
    assert msg.arbitration_id == 0x111 and not msg.is_extended_id and msg.dlc == 8
    assert bytes(msg.data) == struct.pack(">hhhh", round(v * 1000), round(w * 1000), 0, 0)


def test_motion_command_known_vector() -> None:
    # io-ecosystem.md §3: encode(linear=0.5, angular=-0.3) is 01f4fed400000000
    assert bytes(codec.motion_command(0.5, -0.3).data).hex() == "01f4fed400000000"


def test_motion_command_out_of_dbc_range_is_refused() -> None:
    with pytest.raises(Exception, match="1.5"):
        codec.motion_command(3.0, 0.0)


def test_control_mode_config_0x421_and_state_reset_0x441() -> None:
    # ControlModeConfigFrame {uint8 mode; 7 reserved}; StateResetConfigFrame {uint8 error_clear_byte; 7 reserved}
    msg = codec.control_mode_config(codec.MODE_CAN)
    assert msg.arbitration_id == 0x421 and bytes(msg.data) == struct.pack(">B7x", 0x01)
    msg = codec.state_reset(0x00)
    assert msg.arbitration_id == 0x441 and bytes(msg.data) == struct.pack(">B7x", 0x00)


def test_system_state_0x211_decodes_ugv_sdk_layout() -> None:
    # SystemStateFrame {u8 vehicle_state; u8 control_mode; struct16 battery (0.1 V); struct16 error_code; u8; u8 count}
    raw = struct.pack(">BBHHBB", 1, 1, 245, 0x0104, 0, 17)
    values = codec.decode(can.Message(arbitration_id=0x211, data=raw, is_extended_id=False))
    assert values["vehicle_state"] == 1 and values["control_mode"] == 1
    assert values["battery_voltage"] == pytest.approx(24.5)
    assert values["error_code"] == 0x0104 and values["count"] == 17
    assert bytes(codec.system_state(1, 1, 24.5, 0x0104, 17).data) == raw


def test_motion_state_0x221_and_odometry_0x311() -> None:
    raw = struct.pack(">hhhh", -420, 1234, 0, 0)
    values = codec.decode(can.Message(arbitration_id=0x221, data=raw, is_extended_id=False))
    assert values["linear_velocity"] == pytest.approx(-0.42) and values["angular_velocity"] == pytest.approx(1.234)
    # OdometryFrame {struct32 left_wheel; struct32 right_wheel}: int32 millimetres, msb first
    raw = struct.pack(">ii", 123456, -7890)
    values = codec.decode(can.Message(arbitration_id=0x311, data=raw, is_extended_id=False))
    assert values["left_wheel"] == pytest.approx(123.456) and values["right_wheel"] == pytest.approx(-7.890)
    assert bytes(codec.odometry(123.456, -7.890).data) == raw
    assert bytes(codec.motion_state(-0.42, 1.234).data) == struct.pack(">hhhh", -420, 1234, 0, 0)


def test_wrong_length_frame_is_rejected() -> None:
    with pytest.raises(Exception, match="size|length|bytes"):
        codec.decode(can.Message(arbitration_id=0x311, data=b"\x00\x01\x02", is_extended_id=False))


def test_dbc_ships_as_package_data() -> None:
    names = {m.name for m in codec.database().messages}
    assert {"MotionCommand", "ControlModeConfig", "StateResetConfig", "SystemState", "MotionState", "Odometry"} <= names


# --- Kobuki (protocol appendix: AA 55 | len | sub-payloads | XOR of len+payload; LSB first) ---------------------
@pytest.mark.parametrize("speed,radius", [(200, 0), (-150, 0), (115, 1), (-57, 1), (300, 500)])
def test_base_control_packet(speed: int, radius: int) -> None:
    body = struct.pack("<BBBhh", 6, 1, 4, speed, radius)  # length 6; id 1, length 4, int16 speed, int16 radius
    expected = b"\xaa\x55" + body + bytes([_xor(body)])
    assert kp.packet(kp.base_control(speed, radius)) == expected


def test_velocity_conversion_follows_the_appendix_table() -> None:
    assert kp.velocity_to_speed_radius(0.25, 0.0) == (250, 0)  # pure translation
    w = 1.0
    assert kp.velocity_to_speed_radius(0.0, w) == (round(w * 230 / 2), 1)  # pure rotation: w * b / 2, radius 1
    v, w = 0.2, 0.5  # radius 400 mm > 1: speed * (R + b/2) / R
    assert kp.velocity_to_speed_radius(v, w) == (round(200 * (400 + 115) / 400), 400)
    v_back, w_back = kp.speed_radius_to_velocity(*kp.velocity_to_speed_radius(v, w))
    assert v_back == pytest.approx(v, abs=2e-3) and w_back == pytest.approx(w, abs=5e-3)


def test_basic_sensor_data_and_inertial_decode_documented_layout() -> None:
    # Basic Sensor Data (id 1, len 15): u16 timestamp, u8 bumper, u8 wheel drop, u8 cliff, u16 L enc, u16 R enc,
    # s8 L pwm, s8 R pwm, u8 button, u8 charger, u8 battery (0.1 V), u8 overcurrent
    data = struct.pack("<HBBBHHbbBBBB", 65530, 0x02, 0, 0x04, 65535, 12, -5, 7, 1, 6, 161, 0)
    basic = kp.BasicSensorData.decode(data)
    assert (basic.timestamp_ms, basic.bumper, basic.cliff, basic.left_encoder, basic.right_encoder) == (
        65530, 2, 4, 65535, 12
    )
    assert basic.left_pwm == -5 and basic.battery_dv == 161
    assert basic.encode() == bytes([1, 15]) + data
    inertial = kp.Inertial.decode(struct.pack("<hhBBB", -9000, 1234, 0, 0, 0))
    assert inertial.angle_cdeg == -9000 and inertial.rate_cdeg_s == 1234


def test_stream_parser_resyncs_over_garbage_and_bad_checksums() -> None:
    good = [kp.packet(kp.base_control(i * 10, 0)) for i in range(5)]
    bad = bytearray(good[0])
    bad[-1] ^= 0xFF
    rng = random.Random(3)
    noise = bytes(rng.randrange(256) for _ in range(200)).replace(b"\xaa\x55", b"\xaa\x54")
    stream = noise + good[0] + bytes(bad) + b"\xaa\x55\x01" + good[1] + noise + good[2] + good[3] + good[4]
    parser = kp.StreamParser()
    payloads = []
    for i in range(0, len(stream), 7):  # arbitrary chunking, as serial reads deliver
        payloads += parser.feed(stream[i : i + 7])
    assert payloads == [g[3:-1] for g in good]
    assert parser.bad_checksum >= 1 and parser.bad_length >= 1 and parser.skipped_bytes >= 400
    assert kp.subpayloads(payloads[1]) == [(1, struct.pack("<hh", 10, 0))]


def test_truncated_subpayload_is_an_error() -> None:
    with pytest.raises(ValueError, match="runs past"):
        kp.subpayloads(bytes([1, 15, 0, 0]))
    assert math.isclose(kp.TICKS_PER_M, 11724.41658)
