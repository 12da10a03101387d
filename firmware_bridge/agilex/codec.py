"""Encode and decode AgileX protocol V2 frames with cantools, from the DBC shipped next to this file.

The DBC is hand-written from ugv_sdk's `agilex_protocol_v2.h` (big-endian struct16_t/struct32_t fields); the golden
byte tests check it against those struct layouts, not against this module.
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources

import can
import cantools

MOTION_COMMAND_ID = 0x111
CONTROL_MODE_CONFIG_ID = 0x421
STATE_RESET_CONFIG_ID = 0x441
SYSTEM_STATE_ID = 0x211
MOTION_STATE_ID = 0x221
ODOMETRY_ID = 0x311
FEEDBACK_IDS = (SYSTEM_STATE_ID, MOTION_STATE_ID, ODOMETRY_ID)
COMMAND_IDS = (MOTION_COMMAND_ID, CONTROL_MODE_CONFIG_ID, STATE_RESET_CONFIG_ID)

MODE_STANDBY, MODE_CAN, MODE_UART, MODE_RC = 0, 1, 2, 3
MODE_NAMES = {MODE_STANDBY: "standby", MODE_CAN: "can", MODE_UART: "uart", MODE_RC: "rc"}
VEHICLE_NORMAL, VEHICLE_ESTOP, VEHICLE_EXCEPTION = 0, 1, 2


@lru_cache(maxsize=1)
def database() -> cantools.database.can.Database:
    """The AgileX V2 subset DBC (package data)."""
    text = resources.files("firmware_bridge.agilex").joinpath("agilex_v2.dbc").read_text()
    return cantools.database.load_string(text, database_format="dbc")


def _frame(frame_id: int, signals: dict) -> can.Message:
    msg = database().get_message_by_frame_id(frame_id)
    return can.Message(arbitration_id=frame_id, data=msg.encode(signals), is_extended_id=False)


def motion_command(linear_mps: float, angular_radps: float, lateral_mps: float = 0.0, steering_rad: float = 0.0):
    """0x111; cantools enforces the DBC ranges (a last-line clamp check: out of range raises EncodeError)."""
    return _frame(
        MOTION_COMMAND_ID,
        {
            "linear_velocity": round(linear_mps, 3),
            "angular_velocity": round(angular_radps, 3),
            "lateral_velocity": round(lateral_mps, 3),
            "steering_angle": round(steering_rad, 3),
        },
    )


def control_mode_config(mode: int = MODE_CAN) -> can.Message:
    """0x421: 0x01 switches the base from standby into CAN command mode."""
    return _frame(CONTROL_MODE_CONFIG_ID, {"mode": mode, "reserved": 0})


def state_reset(error_clear_byte: int = 0x00) -> can.Message:
    """0x441: 0x00 clears all errors."""
    return _frame(STATE_RESET_CONFIG_ID, {"error_clear_byte": error_clear_byte, "reserved": 0})


def system_state(vehicle_state: int, control_mode: int, battery_v: float, error_code: int, count: int):
    """0x211 (the simulated firmware sends it)."""
    return _frame(
        SYSTEM_STATE_ID,
        {
            "vehicle_state": vehicle_state,
            "control_mode": control_mode,
            "battery_voltage": round(battery_v, 1),
            "error_code": error_code,
            "reserved": 0,
            "count": count & 0xFF,
        },
    )


def motion_state(linear_mps: float, angular_radps: float) -> can.Message:
    """0x221 (the simulated firmware sends it)."""
    return _frame(
        MOTION_STATE_ID,
        {
            "linear_velocity": round(linear_mps, 3),
            "angular_velocity": round(angular_radps, 3),
            "lateral_velocity": 0.0,
            "steering_angle": 0.0,
        },
    )


def odometry(left_m: float, right_m: float) -> can.Message:
    """0x311: accumulated wheel travel, int32 millimetres on the wire."""
    return _frame(ODOMETRY_ID, {"left_wheel": round(left_m, 3), "right_wheel": round(right_m, 3)})


def decode(msg: can.Message) -> dict:
    """Decode a known frame into physical values (numbers, not enum names); raises on bad length or unknown id."""
    return database().decode_message(msg.arbitration_id, bytes(msg.data), decode_choices=False)
