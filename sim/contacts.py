"""`ContactWatch`: counts the sim robot's contacts with walls and objects while it drives, at the firmware's rate.

The simulated firmware integrates the commanded velocities without physics, so the robot would drive through a wall;
the watch puts the robot's body (`SimWorld.set_body`) at the firmware's true pose every `period_s` and asks pybullet
which bodies it touches. A contact event is the start of a touch with one object (or the structure, id 0); the watch
also keeps the smallest clearance between body and anything seen over its lifetime.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

from sim.world import SimWorld

PoseFn = Callable[[], tuple[float, float, float]]


class ContactWatch:
    """A daemon thread sampling `pose_fn()` (odometry-frame pose, placed in the world by `origin_pose`)."""

    def __init__(self, world: SimWorld, pose_fn: PoseFn, origin_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 period_s: float = 0.02) -> None:
        self.world, self.pose_fn, self.period_s = world, pose_fn, period_s
        self.origin = tuple(float(v) for v in origin_pose)
        self.total = 0
        self.events: list[dict] = []
        self.min_clearance_m = math.inf
        self._touching: set[int] = set()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    def world_pose(self) -> tuple[float, float, float]:
        x, y, yaw = self.pose_fn()
        ox, oy, oyaw = self.origin
        c, s = math.cos(oyaw), math.sin(oyaw)
        return ox + c * x - s * y, oy + s * x + c * y, oyaw + yaw

    def sample(self) -> None:
        """One check now (the thread calls this every period; tests may call it directly)."""
        pose = self.world_pose()
        touching, clearance = self.world.contacts_at(pose)
        with self._lock:
            self.min_clearance_m = min(self.min_clearance_m, clearance)
            now = set(touching)
            for oid in sorted(now - self._touching):
                self.total += 1
                self.events.append({"object": oid, "pose": [round(v, 3) for v in pose], "t_s": time.monotonic()})
            self._touching = now

    def snapshot(self) -> dict:
        """{"contacts": events so far, "touching": ids touched now, "min_clearance_m": smallest clearance}."""
        with self._lock:
            return {"contacts": self.total, "touching": sorted(self._touching),
                    "min_clearance_m": None if math.isinf(self.min_clearance_m) else round(self.min_clearance_m, 4),
                    "events": list(self.events)}

    def start(self) -> ContactWatch:
        self.sample()
        self._thread = threading.Thread(target=self._run, name="sim-contacts", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                self.sample()
            except Exception:  # noqa: BLE001 - the world closed under the watch at shutdown
                if self.world._cid is None:
                    return
                raise

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
