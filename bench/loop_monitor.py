"""bench-loop's `full` variant rig: the AgileX sim firmware on a private virtual CAN bus behind the real bridge, and
a camera that loops over the fixture's frames for a real `CollisionMonitor` (bench/loop.py explains the variant)."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

FIXTURE = Path(__file__).resolve().parents[1] / "tests" / "data" / "static"
CAMERA_FPS = 30.0


class CameraLoop:
    """The monitor's camera: the fixture's frames over and over, each a fresh shallow copy (the pose join sets the
    odometry's pose on it, as on a live frame)."""

    def __init__(self, frames: list[Any]) -> None:
        self.frames, self.count = frames, 0

    def read(self, timeout_s: float = 1.0) -> Any:
        import copy

        frame = copy.copy(self.frames[self.count % len(self.frames)])
        self.count += 1
        return frame


def _monitored_base(stack: Any, gate: Any, counter: dict[str, float]) -> tuple[Any, Any, Any]:
    """(base, monitor, pose_of): the AgileX sim firmware on a private virtual bus, the real bridge over it with the
    short-motion limits, and a `CollisionMonitor` on a looping camera whose reader thread's CPU time is counted."""

    from firmware_bridge.factory import open_base
    from firmware_bridge.sim.agilex import AgilexSimFirmware
    from runtime.poses.odometry_join import odometry_pose_join
    from runtime.safety.collision_monitor import CollisionMonitor
    from runtime.sources import open_recording

    with open_recording(FIXTURE) as recording:
        frames = list(recording)
    channel = f"bench-loop-{os.getpid()}-{time.monotonic_ns()}"
    firmware = AgilexSimFirmware(channel=channel, interface="virtual").start()
    stack.callback(firmware.stop)
    base = stack.enter_context(open_base("agilex", channel=channel, interface="virtual", limits="test"))
    monitor = CollisionMonitor(CameraLoop(frames), base, gate.T_base_cam, gate.footprint, gate.config,
                               base.limits.max_linear_mps, fps=CAMERA_FPS)
    read_loop = monitor._read_loop

    def timed_read_loop(*args: Any) -> None:
        t0 = time.thread_time()
        try:
            read_loop(*args)
        finally:
            counter["monitor_cpu_s"] += time.thread_time() - t0

    monitor._read_loop = timed_read_loop  # type: ignore[method-assign]
    return base, monitor, odometry_pose_join(base, gate.T_base_cam)


def _time_motions(driver: Any, counter: dict[str, float]) -> None:
    """Count the time the step waits for the base (each monitored motion, with the reset after a monitor stop)."""
    run = driver._run

    def timed(*args: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return run(*args)
        finally:
            counter["motion_s"] += time.perf_counter() - t0
            counter["motions"] += 1

    driver._run = timed
