"""A simulated AgileX protocol V2 base firmware: standby until 0x421, a 500 ms command timeout, injectable e-stop,
RC override, error codes, slip and odometry noise, 50 Hz feedback (0x211, 0x221, 0x311), diff-drive ground truth.
Not ideal on purpose: its true track may differ from the host's, turns slip (`set_slip`), wheel travel and the reported
rate are noisy (`set_noise`), feedback timing jitters (`jitter_s`). Its 0x221 angular rate is the body's rate (slip
included), as a base that measures its own rotation reports it; check a real base with a measured turn.

In-process: `AgilexSimFirmware(channel="dynam3d-sim", interface="virtual").start()`. As its own process, reachable over
SLCAN on a pty: `python -m firmware_bridge.sim.agilex` prints {"channel": "/dev/pts/N"} and answers JSON commands on
stdin (`state`, `estop`, `release_estop`, `rc`, `release_rc`, `quit`).
"""

from __future__ import annotations

import argparse
import collections
import logging
import math
import random
import sys
import threading
import time

import can

from firmware_bridge.agilex import codec
from firmware_bridge.sim.control import serve_commands
from firmware_bridge.sim.kinematics import DiffDrive
from firmware_bridge.sim.slcan_pty import SlcanPtyBus

log = logging.getLogger(__name__)


class AgilexSimFirmware:
    """The simulated base. One thread receives commands between 20 ms ticks and sends feedback on each tick."""

    def __init__(
        self,
        channel: str = "dynam3d-sim",
        interface: str = "virtual",
        track_m: float = 0.5,
        period_s: float = 0.02,
        command_timeout_s: float = 0.5,
        battery_v: float = 25.2,
        jitter_s: float = 0.0,
        seed: int = 0,
    ) -> None:
        if interface not in ("virtual", "slcan-pty"):
            raise ValueError(f"AgilexSimFirmware: interface must be 'virtual' or 'slcan-pty', got {interface!r}")
        self.channel = channel
        self.interface = interface
        self.period_s = period_s
        self.command_timeout_s = command_timeout_s
        self.battery_v = battery_v
        self.drive = DiffDrive(track_m, rng=random.Random(seed))
        self.jitter_s = jitter_s  # each feedback interval is period_s +- uniform(jitter_s)
        self._jitter_rng = random.Random(seed + 1)
        self._lock = threading.RLock()
        self._bus: can.BusABC | SlcanPtyBus | None = None
        self._thread: threading.Thread | None = None
        self._running = False
        self.mode = codec.MODE_STANDBY
        self.vehicle_state = codec.VEHICLE_NORMAL
        self.error_code = 0
        self._rc = False
        self._feedback_paused = False
        self._target = (0.0, 0.0)
        self._count = 0
        self.last_command_s = -math.inf
        self.last_nonzero_command_s = -math.inf
        self.last_feedback_s = -math.inf
        self.timeouts = 0
        self.stopped_by_timeout_s: float | None = None  # monotonic time the 500 ms timeout zeroed a moving base
        self.ignored_commands = 0
        self.bad_frames = 0
        self.commands: collections.deque = collections.deque(maxlen=2000)  # (t, v, w) of accepted 0x111
        self.frames_rx = 0

    # --- lifecycle ----------------------------------------------------------------------------------------------
    @property
    def host_channel(self) -> str:
        """The channel the host backend should open (the pty slave for SLCAN)."""
        if isinstance(self._bus, SlcanPtyBus):
            return self._bus.slave_path
        return self.channel

    @property
    def host_interface(self) -> str:
        return "slcan" if self.interface == "slcan-pty" else "virtual"

    def start(self) -> AgilexSimFirmware:
        if self.interface == "virtual":
            self._bus = can.Bus(interface="virtual", channel=self.channel, receive_own_messages=False)
        else:
            self._bus = SlcanPtyBus()
        self._running = True
        self._thread = threading.Thread(target=self._run, name="agilex-sim", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None

    def __enter__(self) -> AgilexSimFirmware:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- injections ---------------------------------------------------------------------------------------------
    def inject_estop(self, on: bool = True) -> None:
        """Press (or release) the e-stop: the base brakes at once and reports vehicle_state ESTOP."""
        with self._lock:
            self.vehicle_state = codec.VEHICLE_ESTOP if on else codec.VEHICLE_NORMAL
            if on:
                self._target = (0.0, 0.0)

    def inject_rc_override(self, on: bool = True) -> None:
        """The RC transmitter takes control (mode RC, CAN commands ignored); on release the base is in standby and
        needs 0x421 again."""
        with self._lock:
            self._rc = on
            self.mode = codec.MODE_RC if on else codec.MODE_STANDBY
            self._target = (0.0, 0.0)

    def inject_error(self, code: int) -> None:
        with self._lock:
            self.error_code = code

    def set_slip(self, linear: float = 0.0, angular: float = 0.0) -> None:
        """Fraction of commanded motion lost between wheels and floor (skid-steer turns slip most)."""
        with self._lock:
            self.drive.slip_linear, self.drive.slip_angular = linear, angular

    def set_noise(self, odom_noise_m: float, rate_noise_radps: float = 0.0) -> None:
        """Per-step wheel-travel noise (std, m) and noise on the reported body rate (std, rad/s)."""
        with self._lock:
            self.drive.odom_noise_m = odom_noise_m
            self.drive.rate_noise_radps = rate_noise_radps

    def set_blocked(self, blocked: bool = True) -> None:
        """Wheels blocked (stall): nothing turns, odometry stands still."""
        with self._lock:
            self.drive.blocked = blocked

    def pause_feedback(self, paused: bool = True) -> None:
        """Stop (or resume) sending feedback, as a broken RX wire would."""
        with self._lock:
            self._feedback_paused = paused

    def send_raw(self, msg: can.Message) -> None:
        """Put any frame on the bus from the base side (garbage tests)."""
        if self._bus is not None:
            self._bus.send(msg)

    # --- readouts -----------------------------------------------------------------------------------------------
    def true_pose(self) -> tuple[float, float, float]:
        """Ground-truth (x_m, y_m, yaw_rad), yaw unwrapped."""
        with self._lock:
            return self.drive.pose()

    def true_velocity(self) -> tuple[float, float]:
        with self._lock:
            return self.drive.linear_mps, self.drive.angular_radps

    def state(self) -> dict:
        with self._lock:
            x, y, yaw = self.drive.pose()
            return {
                "x_m": x, "y_m": y, "yaw_rad": yaw,
                "linear_mps": self.drive.linear_mps, "angular_radps": self.drive.angular_radps,
                "mode": self.mode, "vehicle_state": self.vehicle_state, "timeouts": self.timeouts,
                "stopped_by_timeout_s": self.stopped_by_timeout_s, "last_command_s": self.last_command_s,
                "last_nonzero_command_s": self.last_nonzero_command_s,
                "now_s": time.monotonic(), "ignored_commands": self.ignored_commands, "bad_frames": self.bad_frames,
            }  # fmt: skip

    # --- firmware -----------------------------------------------------------------------------------------------
    def _handle(self, msg: can.Message, now: float) -> None:
        self.frames_rx += 1
        fid = msg.arbitration_id
        if fid not in codec.COMMAND_IDS:
            return  # other nodes' traffic
        try:
            values = codec.decode(msg)
        except Exception:
            self.bad_frames += 1
            return
        with self._lock:
            if fid == codec.CONTROL_MODE_CONFIG_ID:
                if int(values["mode"]) == codec.MODE_CAN and not self._rc:
                    self.mode = codec.MODE_CAN
            elif fid == codec.STATE_RESET_CONFIG_ID:
                if int(values["error_clear_byte"]) == 0:
                    self.error_code = 0
            else:
                if self.mode != codec.MODE_CAN or self.vehicle_state != codec.VEHICLE_NORMAL:
                    self.ignored_commands += 1
                    return
                self._target = (float(values["linear_velocity"]), float(values["angular_velocity"]))
                self.last_command_s = now
                if self._target != (0.0, 0.0):
                    self.last_nonzero_command_s = now
                self.commands.append((now, *self._target))

    def _tick(self, now: float, dt: float) -> list[can.Message]:
        with self._lock:
            moving = self._target != (0.0, 0.0)
            if moving and now - self.last_command_s > self.command_timeout_s:
                self._target = (0.0, 0.0)
                self.timeouts += 1
                self.stopped_by_timeout_s = now
                log.info("agilex sim: command timeout, base stopped")
            if self.vehicle_state != codec.VEHICLE_NORMAL or self.mode != codec.MODE_CAN:
                self._target = (0.0, 0.0)
            self.drive.step(*self._target, dt)
            if self._feedback_paused:
                return []
            self._count += 1
            self.last_feedback_s = now
            return [
                codec.system_state(self.vehicle_state, self.mode, self.battery_v, self.error_code, self._count),
                codec.motion_state(self.drive.linear_mps, self.drive.body_rate_radps),
                codec.odometry(self.drive.left_m, self.drive.right_m),
            ]

    def _run(self) -> None:
        bus = self._bus
        assert bus is not None
        next_t = time.monotonic() + self.period_s
        last = time.monotonic()
        while self._running:
            now = time.monotonic()
            if now < next_t:
                msg = bus.recv(timeout=next_t - now)
                if msg is not None:
                    self._handle(msg, time.monotonic())
                continue
            frames = self._tick(now, now - last)
            last = now
            for frame in frames:
                try:
                    bus.send(frame)
                except (can.CanError, OSError) as exc:
                    log.debug("agilex sim: send failed: %s", exc)
            next_t += self.period_s
            if next_t < now:
                next_t = now + self.period_s
            if self.jitter_s > 0:
                next_t += self._jitter_rng.uniform(-self.jitter_s, self.jitter_s)


def main(argv: list[str] | None = None) -> int:
    """Run the simulated base in this process behind an SLCAN pty; JSON commands on stdin, replies on stdout."""
    parser = argparse.ArgumentParser(description="simulated AgileX V2 base behind an SLCAN pty")
    parser.add_argument("--track-m", type=float, default=0.5, help="wheel separation of the simulated base")
    parser.add_argument("--slip-angular", type=float, default=0.0, help="fraction of commanded rotation lost")
    parser.add_argument("--jitter-s", type=float, default=0.0, help="feedback timing jitter (+- seconds)")
    args = parser.parse_args(argv)
    sim = AgilexSimFirmware(interface="slcan-pty", track_m=args.track_m, jitter_s=args.jitter_s).start()
    sim.set_slip(angular=args.slip_angular)
    actions = {
        "estop": lambda: sim.inject_estop(True),
        "release_estop": lambda: sim.inject_estop(False),
        "rc": lambda: sim.inject_rc_override(True),
        "release_rc": lambda: sim.inject_rc_override(False),
    }
    return serve_commands(sim, sim.host_channel, actions)


if __name__ == "__main__":
    sys.exit(main())
