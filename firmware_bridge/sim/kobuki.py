"""A simulated Kobuki firmware on a pty: parses Base Control packets, integrates diff-drive kinematics, streams Basic
Sensor Data (wrapping 16-bit encoder ticks) and Inertial (gyro heading of the true pose) at 50 Hz. Like the real
firmware it has no command timeout: a host that dies leaves the base moving.

In-process: `KobukiSimFirmware().start()`, then open `sim.port`. As a process: `python -m firmware_bridge.sim.kobuki`
prints {"channel": "/dev/pts/N"} and answers `state` / `bumper` / `release_bumper` / `quit` on stdin with JSON.
"""

from __future__ import annotations

import argparse
import collections
import logging
import math
import os
import select
import sys
import threading
import time

from firmware_bridge.kobuki import protocol as kp
from firmware_bridge.sim.control import serve_commands
from firmware_bridge.sim.kinematics import DiffDrive
from firmware_bridge.sim.pty_pair import close_fds, open_raw_pty

log = logging.getLogger(__name__)


class KobukiSimFirmware:
    """The simulated Kobuki. One thread: read commands between 20 ms ticks, send feedback on each tick."""

    def __init__(self, period_s: float = 0.02, battery_v: float = 16.1) -> None:
        self.period_s = period_s
        self.battery_v = battery_v
        self.drive = DiffDrive(kp.WHEELBASE_M)
        self._lock = threading.RLock()
        self._parser = kp.StreamParser()
        self._master: int | None = None
        self._slave: int | None = None
        self.port = ""
        self._thread: threading.Thread | None = None
        self._running = False
        self._target = (0.0, 0.0)
        self._paused = False
        self.bumper = 0
        self.cliff = 0
        self.wheel_drop = 0
        self.commands_rx = 0
        self.last_command_s = -math.inf
        self.commands: collections.deque = collections.deque(maxlen=2000)  # (t, v, w) of every Base Control
        self.dropped_tx = 0
        self._t0 = time.monotonic()

    @property
    def bad_packets(self) -> int:
        return self._parser.bad_checksum + self._parser.bad_length

    def start(self) -> KobukiSimFirmware:
        self._master, self._slave, self.port = open_raw_pty()
        self._running = True
        self._thread = threading.Thread(target=self._run, name="kobuki-sim", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        close_fds(self._master, self._slave)
        self._master = self._slave = None

    def __enter__(self) -> KobukiSimFirmware:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- injections ---------------------------------------------------------------------------------------------
    def inject_bumper(self, flags: int = 0x02) -> None:
        with self._lock:
            self.bumper = flags

    def inject_cliff(self, flags: int = 0x02) -> None:
        with self._lock:
            self.cliff = flags

    def set_slip(self, linear: float = 0.0, angular: float = 0.0) -> None:
        with self._lock:
            self.drive.slip_linear, self.drive.slip_angular = linear, angular

    def set_blocked(self, blocked: bool = True) -> None:
        with self._lock:
            self.drive.blocked = blocked

    def pause_feedback(self, paused: bool = True) -> None:
        with self._lock:
            self._paused = paused

    def send_raw(self, data: bytes) -> None:
        """Raw bytes to the host (garbage tests)."""
        self._write(data)

    def true_pose(self) -> tuple[float, float, float]:
        with self._lock:
            return self.drive.pose()

    def true_velocity(self) -> tuple[float, float]:
        with self._lock:
            return self.drive.linear_mps, self.drive.angular_radps

    def state(self) -> dict:
        with self._lock:
            x, y, yaw = self.drive.pose()
            return {
                "x_m": x, "y_m": y, "yaw_rad": yaw, "linear_mps": self.drive.linear_mps,
                "angular_radps": self.drive.angular_radps, "commands_rx": self.commands_rx,
                "bad_packets": self.bad_packets, "now_s": time.monotonic(),
            }  # fmt: skip

    # --- firmware -----------------------------------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        if self._master is None:
            return
        try:
            os.write(self._master, data)
        except OSError:  # host not reading: drop, like a UART with nobody listening
            self.dropped_tx += 1

    def _on_payload(self, payload: bytes) -> None:
        try:
            parts = kp.subpayloads(payload)
        except ValueError:
            return
        for sid, data in parts:
            if sid == kp.CMD_BASE_CONTROL and len(data) == 4:
                speed, radius = int.from_bytes(data[0:2], "little", signed=True), int.from_bytes(
                    data[2:4], "little", signed=True
                )
                with self._lock:
                    self._target = kp.speed_radius_to_velocity(speed, radius)
                    self.commands_rx += 1
                    self.last_command_s = time.monotonic()
                    self.commands.append((self.last_command_s, *self._target))

    def _feedback_packet(self) -> bytes:
        d = self.drive
        heading_deg = math.degrees(math.atan2(math.sin(d.yaw_rad), math.cos(d.yaw_rad)))
        true_w = d.angular_radps * (1.0 - d.slip_angular)
        basic = kp.BasicSensorData(
            timestamp_ms=int((time.monotonic() - self._t0) * 1000),
            bumper=self.bumper, wheel_drop=self.wheel_drop, cliff=self.cliff,
            left_encoder=int(round(d.left_m * kp.TICKS_PER_M)), right_encoder=int(round(d.right_m * kp.TICKS_PER_M)),
            left_pwm=0, right_pwm=0, button=0, charger=0, battery_dv=int(round(self.battery_v * 10)), overcurrent=0,
        )  # fmt: skip
        inertial = kp.Inertial(int(round(heading_deg * 100)), int(round(math.degrees(true_w) * 100)))
        return kp.packet(basic.encode() + inertial.encode())

    def _run(self) -> None:
        next_t = time.monotonic() + self.period_s
        last = time.monotonic()
        while self._running:
            now = time.monotonic()
            if now < next_t:
                r, _, _ = select.select([self._master], [], [], next_t - now)
                if r:
                    try:
                        data = os.read(self._master, 4096)
                    except (BlockingIOError, OSError):
                        data = b""
                    for payload in self._parser.feed(data):
                        self._on_payload(payload)
                continue
            with self._lock:
                self.drive.step(*self._target, now - last)
                pkt = None if self._paused else self._feedback_packet()
            last = now
            if pkt is not None:
                self._write(pkt)
            next_t += self.period_s
            if next_t < now:
                next_t = now + self.period_s


def main(argv: list[str] | None = None) -> int:
    """Run the simulated Kobuki in this process on a pty; JSON commands on stdin, replies on stdout."""
    argparse.ArgumentParser(description="simulated Kobuki base on a pty").parse_args(argv)
    sim = KobukiSimFirmware().start()
    actions = {"bumper": lambda: sim.inject_bumper(0x02), "release_bumper": lambda: sim.inject_bumper(0)}
    return serve_commands(sim, sim.port, actions)


if __name__ == "__main__":
    sys.exit(main())
