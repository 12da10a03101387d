"""`AgilexV2Base`: the AgileX protocol V2 backend over python-can (SocketCAN on the robot, `virtual` in-process,
SLCAN over a serial port or pty). A receive thread of its own decodes feedback into one locked state
(`agilex.feedback`); a malformed line from an SLCAN adapter is a bad frame and a link fault that `reset()` clears, and
receive errors are logged rate-limited. SLCAN writes go straight to the port's descriptor (`wire.write_all`), so a
busy host never turns a completed write into a false timeout."""

from __future__ import annotations

import logging
import threading
import time

import can

from firmware_bridge.agilex import codec
from firmware_bridge.agilex.feedback import AgilexState
from firmware_bridge.agilex.slcan import SlcanReader
from firmware_bridge.base import MotionBase
from firmware_bridge.errors import BridgeConfigError, LinkError
from firmware_bridge.limits import BaseLimits
from firmware_bridge.types import Feedback
from firmware_bridge.wire import RateLimitedLog, write_all

log = logging.getLogger(__name__)

INTERFACES = ("socketcan", "virtual", "slcan")
BITRATE = 500_000
WRITE_TIMEOUT_S = 0.05  # a real timeout: bytes still unsent after this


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


def check_encodable(limits: BaseLimits) -> None:
    """The limits' speeds must fit 0x111's signal ranges in the DBC, or the encoder would raise mid-motion."""
    msg = codec.database().get_message_by_frame_id(codec.MOTION_COMMAND_ID)
    for key, signal in (("max_linear_mps", "linear_velocity"), ("max_angular_radps", "angular_velocity")):
        sig = msg.get_signal_by_name(signal)
        value = getattr(limits, key)
        if value > sig.maximum or -value < sig.minimum:
            raise BridgeConfigError(
                f"base limits {limits.name!r}: {key} = {value} is above what the AgileX 0x111 frame can carry "
                f"({sig.name} range [{sig.minimum}, {sig.maximum}]); lower {key}"
            )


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
        check_encodable(self.limits)
        self.channel = channel
        self.interface = interface
        self._bus = bus
        self._state = AgilexState(self.limits, self.health)
        self._rx_fault: str | None = None
        self._rx_thread: threading.Thread | None = None
        self._rx_running = False
        self._rx_log = RateLimitedLog(log)
        self._bad_log = RateLimitedLog(log, logging.WARNING)

    # --- link ---------------------------------------------------------------------------------------------------
    def _open(self) -> None:
        if self._bus is None:
            self._bus = open_can_bus(self.interface, self.channel)
        self._rx_running = True
        self._rx_thread = threading.Thread(target=self._rx_loop, name="agilex-rx", daemon=True)
        self._rx_thread.start()

    def _close(self) -> None:
        self._rx_running = False
        if self._rx_thread is not None:
            self._rx_thread.join(timeout=1.0)
            self._rx_thread = None
        if self._bus is not None:
            try:
                self._bus.shutdown()
            except Exception as exc:  # closing must not raise
                log.debug("bus shutdown: %s", exc)
            self._bus = None

    def _put(self, msg: can.Message) -> None:
        bus = self._bus
        if bus is None:
            raise LinkError("agilex: the CAN bus is closed")
        port = getattr(bus, "serialPortOrig", None)  # python-can's slcan bus
        if port is not None and getattr(port, "fd", None) is not None:
            line = f"t{msg.arbitration_id:03X}{msg.dlc:d}{bytes(msg.data).hex().upper()}\r".encode()
            write_all(port.fd, line, WRITE_TIMEOUT_S, f"agilex: SLCAN send of 0x{msg.arbitration_id:03x}")
            return
        try:
            bus.send(msg, timeout=WRITE_TIMEOUT_S)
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

    def _clear_link_fault(self) -> None:
        if self._rx_thread is not None and self._rx_thread.is_alive():
            self._rx_fault = None  # the next receive error sets it again; reset() then checks fresh feedback

    def feed_gyro(self, stamp_s: float, z_rate_radps: float) -> None:
        """A gyro sample (rad/s about the base's z axis, host monotonic stamp) for `heading_source = 'gyro'`."""
        self._state.on_gyro(stamp_s, z_rate_radps)

    def headings(self) -> dict[str, float]:
        """Every heading estimate the backend keeps (base_rate, gyro, wheels), in radians."""
        return self._state.headings()

    # --- feedback -----------------------------------------------------------------------------------------------
    def _rx_loop(self) -> None:
        port = getattr(self._bus, "serialPortOrig", None)
        reader = SlcanReader(port.fd) if port is not None and getattr(port, "fd", None) is not None else None
        while self._rx_running:
            bus = self._bus
            if bus is None:
                return
            try:
                items = reader.poll(0.05) if reader is not None else [bus.recv(timeout=0.05)]
            except (ValueError, IndexError, KeyError, UnicodeDecodeError) as exc:  # python-can's parser
                items = [ValueError(f"{type(exc).__name__}: {exc}")]
            except Exception as exc:  # the port or bus failed: report, keep trying at a slow pace
                self._fault(f"agilex: CAN receive failed: {exc}")
                time.sleep(0.05)
                continue
            for item in items:
                if isinstance(item, ValueError):  # a malformed adapter line: the byte stream cannot be trusted
                    self.health.bad_frames += 1
                    self._fault(f"agilex: malformed frame from the CAN adapter ({item})")
                elif item is not None:
                    self._on_frame(item)

    def _fault(self, text: str) -> None:
        self._rx_fault = text
        self.health.last_error = text
        self._rx_log(text)

    def _on_frame(self, msg: can.Message) -> None:
        now = time.monotonic()
        if msg.is_error_frame:
            self.health.bad_frames += 1
            self._bad_log(f"agilex: CAN error frame 0x{msg.arbitration_id:08x}")
            return
        if msg.arbitration_id not in codec.FEEDBACK_IDS or msg.is_extended_id or msg.is_remote_frame:
            self.health.unknown_frames += 1
            return
        if msg.is_fd or msg.dlc != 8 or len(msg.data) != 8:  # the V2 feedback frames are classic 8-byte frames
            self.health.bad_frames += 1
            return
        try:
            values = codec.decode(msg)
        except Exception as exc:  # undecodable: count and ignore
            self.health.bad_frames += 1
            log.debug("agilex: bad frame 0x%03x %s: %s", msg.arbitration_id, bytes(msg.data).hex(), exc)
            return
        self.health.frames_rx += 1
        self._note_arrival(now)
        if msg.arbitration_id == codec.SYSTEM_STATE_ID:
            self._state.on_system(values, now)
        elif msg.arbitration_id == codec.MOTION_STATE_ID:
            self._state.on_motion(values, now)
        else:
            self._state.on_odometry(values, now)

    def _feedback(self) -> Feedback | None:
        return self._state.feedback()
