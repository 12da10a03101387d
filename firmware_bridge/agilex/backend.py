"""`AgilexV2Base`: the AgileX protocol V2 backend over python-can (SocketCAN on the robot, `virtual` in-process,
SLCAN over a serial port or pty). Feedback is decoded on python-can's Notifier thread into one locked state."""

from __future__ import annotations

import logging
import math
import threading
import time

import can

from firmware_bridge.agilex import codec
from firmware_bridge.base import MotionBase
from firmware_bridge.errors import BridgeConfigError, LinkError
from firmware_bridge.limits import BaseLimits
from firmware_bridge.types import Feedback

log = logging.getLogger(__name__)

INTERFACES = ("socketcan", "virtual", "slcan")
BITRATE = 500_000


def open_can_bus(interface: str, channel: str) -> can.BusABC:
    """A python-can bus for the AgileX link; errors name the bring-up step that is missing."""
    if interface not in INTERFACES:
        raise BridgeConfigError(f"CAN interface {interface!r} is not supported; use one of {INTERFACES}")
    try:
        if interface == "virtual":
            return can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        if interface == "slcan":
            return can.Bus(interface="slcan", channel=channel, bitrate=BITRATE, sleep_after_open=0.05)
        return can.Bus(interface="socketcan", channel=channel)
    except (can.CanError, OSError, ValueError) as exc:
        hint = (
            f"bring the interface up first: `sudo ip link set {channel} up type can bitrate {BITRATE} restart-ms 100`"
            if interface == "socketcan"
            else "check the adapter's serial port path and permissions"
        )
        raise LinkError(f"cannot open CAN {interface} channel {channel!r}: {exc}; {hint}") from exc


class _State:
    """Decoded feedback, written by the Notifier thread and read by the control loop under one lock."""

    def __init__(self, track_m: float) -> None:
        self.lock = threading.Lock()
        self.track_m = track_m
        self.sys_stamp = -math.inf
        self.odom_stamp = -math.inf
        self.vehicle_state = 0
        self.control_mode = codec.MODE_STANDBY
        self.battery_v = math.nan
        self.error_code = 0
        self.linear = 0.0
        self.angular = 0.0
        self.wheels: tuple[float, float] | None = None
        self.distance = 0.0
        self.yaw = 0.0
        self.x = 0.0
        self.y = 0.0
        self.seen_can_mode = False  # since the last enable: leaving CAN mode after this is an RC override


class AgilexV2Base(MotionBase):
    """AgileX V2 over CAN. Sends 0x421 on start, 0x111 from the control loop every period, 0x441 on reset."""

    backend_name = "agilex"

    def __init__(
        self,
        channel: str = "can0",
        interface: str = "socketcan",
        limits: str | BaseLimits = "scout_mini",
        bus: can.BusABC | None = None,
    ) -> None:
        super().__init__(limits)
        self.channel = channel
        self.interface = interface
        self._bus = bus
        self._notifier: can.Notifier | None = None
        self._state = _State(self.limits.track_m)
        self._rx_fault: str | None = None

    # --- link ---------------------------------------------------------------------------------------------------
    def _open(self) -> None:
        if self._bus is None:
            self._bus = open_can_bus(self.interface, self.channel)
        self._notifier = can.Notifier(self._bus, [_Listener(self)], timeout=0.05)

    def _close(self) -> None:
        if self._notifier is not None:
            self._notifier.stop(timeout=1.0)
            self._notifier = None
        if self._bus is not None:
            try:
                self._bus.shutdown()
            except Exception as exc:  # closing must not raise
                log.debug("bus shutdown: %s", exc)
            self._bus = None

    def _put(self, msg: can.Message) -> None:
        if self._bus is None:
            raise LinkError("agilex: the CAN bus is closed")
        try:
            self._bus.send(msg, timeout=0.01)
        except (can.CanError, OSError) as exc:  # ENOBUFS, bus-off, closed bus: report, never retry in a loop
            raise LinkError(f"agilex: CAN send of 0x{msg.arbitration_id:03x} failed: {exc}") from exc

    def _enable(self) -> None:
        with self._state.lock:
            self._state.seen_can_mode = False
        self._put(codec.control_mode_config(codec.MODE_CAN))

    def _clear_errors(self) -> None:
        self._put(codec.state_reset(0x00))

    def _write_velocity(self, linear_mps: float, angular_radps: float) -> None:
        self._put(codec.motion_command(linear_mps, angular_radps))

    def _link_fault(self) -> str | None:
        return self._rx_fault

    # --- feedback -----------------------------------------------------------------------------------------------
    def _on_frame(self, msg: can.Message) -> None:
        now = time.monotonic()
        if msg.is_error_frame:
            self.health.bad_frames += 1
            if self.health.bad_frames in (1, 10, 100, 1000, 10000):  # logged, but never a flood
                log.warning("agilex: CAN error frame 0x%08x (%d bad frames so far)", msg.arbitration_id,
                            self.health.bad_frames)  # fmt: skip
            return
        if msg.arbitration_id not in codec.FEEDBACK_IDS or msg.is_extended_id or msg.is_remote_frame:
            self.health.unknown_frames += 1
            return
        try:
            values = codec.decode(msg)
        except Exception as exc:  # wrong DLC or undecodable: count and ignore
            self.health.bad_frames += 1
            log.debug("agilex: bad frame 0x%03x %s: %s", msg.arbitration_id, bytes(msg.data).hex(), exc)
            return
        self.health.frames_rx += 1
        self._note_arrival(now)
        st = self._state
        with st.lock:
            if msg.arbitration_id == codec.SYSTEM_STATE_ID:
                st.vehicle_state = int(values["vehicle_state"])
                st.control_mode = int(values["control_mode"])
                st.battery_v = float(values["battery_voltage"])
                st.error_code = int(values["error_code"])
                if st.control_mode == codec.MODE_CAN:
                    st.seen_can_mode = True
                st.sys_stamp = now
            elif msg.arbitration_id == codec.MOTION_STATE_ID:
                st.linear = float(values["linear_velocity"])
                st.angular = float(values["angular_velocity"])
            else:
                left, right = float(values["left_wheel"]), float(values["right_wheel"])
                if st.wheels is not None:
                    dl, dr = left - st.wheels[0], right - st.wheels[1]
                    d = 0.5 * (dl + dr)
                    dyaw = (dr - dl) / st.track_m
                    mid = st.yaw + 0.5 * dyaw
                    st.x += d * math.cos(mid)
                    st.y += d * math.sin(mid)
                    st.distance += d
                    st.yaw += dyaw
                st.wheels = (left, right)
                st.odom_stamp = now

    def _feedback(self) -> Feedback | None:
        st = self._state
        with st.lock:
            if st.wheels is None or st.sys_stamp == -math.inf:
                return None
            mode = st.control_mode
            return Feedback(
                stamp_s=min(st.sys_stamp, st.odom_stamp),
                distance_m=st.distance,
                yaw_rad=st.yaw,
                x_m=st.x,
                y_m=st.y,
                linear_mps=st.linear,
                angular_radps=st.angular,
                mode=codec.MODE_NAMES.get(mode, f"0x{mode:02x}"),
                estop=st.vehicle_state == codec.VEHICLE_ESTOP,
                rc_override=st.seen_can_mode and mode != codec.MODE_CAN,
                battery_v=st.battery_v,
                error_code=st.error_code | (0x8000 if st.vehicle_state == codec.VEHICLE_EXCEPTION else 0),
                ready=mode == codec.MODE_CAN,
            )


class _Listener(can.Listener):
    def __init__(self, base: AgilexV2Base) -> None:
        self.base = base

    def on_message_received(self, msg: can.Message) -> None:
        self.base._on_frame(msg)

    def on_error(self, exc: Exception) -> None:
        self.base._rx_fault = f"agilex: CAN receive failed: {exc}"
        self.base.health.last_error = self.base._rx_fault
        log.error("%s", self.base._rx_fault)
