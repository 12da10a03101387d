"""`CollisionMonitor`: watches the camera while the base moves and stops it (the pattern of Nav2's collision_monitor).

The gate checks a motion before it starts, against what was seen then; the monitor covers what changes during it
(a person stepping in) and a camera that stops sending. While a discrete motion runs (on its own thread, blocking in
the bridge), the monitor reads every fresh depth frame and, for a forward motion, counts depth hits in two zones
ahead of the bumper, as wide as the body plus the side margins, between the floor clearance and the body's height:

- stop zone (`SafetyConfig.zones_m`: `reaction_s` at top speed plus `monitor_margin_m`): `base.stop()` now. Only
  obstacles nearer than where the gated motion was planned to end plus the stop distance count, so the wall the gate
  already stopped the motion short of does not trip it;
- slow zone (twice the stop zone): the forward's speed is capped at `slow_ratio` of the top speed through the bridge's
  `set_speed_cap` (`slow_zone`, `applied: true`; a base without it is reported `applied: false`), and the cap is
  lifted once no source has seen the slow zone occupied for `slow_clear_s` (`slow_zone_clear`, with `slowed_s`), and
  at the motion's end.

With a 2D lidar (`lidar`, a `LidarFeed`), every new scan is checked too, on the caller's thread: for a forward, its
echoes in the same zones (`min_lidar_points` of them); for a turn, the rest of the turn's sweep against the whole
circle (the gate's turn check on the scan, from the odometry pose at the scan's middle, with half the side margin so
that what the gate allowed does not trip it); each scan also goes to `on_scan` with that pose (the gate's lidar map).
A forward's echoes are moved back by the distance driven since the scan's middle. A scan older than the mount's
`max_age_s`, or a lidar fault (port gone), stops the base like a silent camera (`lidar_silent`).

A frame gap longer than `camera_silence_s` during any motion (turns too) stops the base. `base.stop()` latches the
bridge; the caller decides whether to `reset()` and go on. Every intervention is returned as a dict for the step
record and the recording.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from runtime.errors import EndOfStream, FrameError, FrameTimeout
from runtime.safety.config import SafetyConfig
from runtime.safety.footprint import Footprint
from runtime.safety.gate import ObstacleGate, depth_points_base
from runtime.sensors.lidar.points import LidarFeed
from runtime.sensors.lidar.scan import LidarError
from runtime.sources import FrameSource

log = logging.getLogger(__name__)

WATCH_PERIOD_S = 0.01
STOP_KINDS = ("stop_zone", "camera_silent", "lidar_silent")  # the interventions that stopped the base


class CollisionMonitor:
    """Runs one motion under watch: `run("forward", 1.5, lambda: base.forward(1.5))` -> (result, interventions)."""

    def __init__(self, source: FrameSource, base: Any, T_base_cam: np.ndarray, footprint: Footprint,
                 config: SafetyConfig, max_linear_mps: float, clock: Callable[[], float] = time.monotonic,
                 fps: float = 30.0, capture_time: Callable[[Any], float | None] | None = None,
                 lidar: LidarFeed | None = None) -> None:
        self.source, self.base, self.footprint, self.config = source, base, footprint, config
        self.T_base_cam = np.asarray(T_base_cam, dtype=np.float64)
        self.stop_zone_m, self.slow_zone_m = config.zones_m(max_linear_mps)
        self.max_linear_mps = max_linear_mps
        self.clock = clock
        self.frames_seen = 0
        self.min_period_s = 1.0 / fps  # a camera delivers at its rate; a renderer (the sim) is paced to it
        self.capture_time = capture_time  # a frame's capture time on `clock` (None: the time read() returned)
        self.on_frame: Callable[[Any], None] | None = None  # every frame read while moving (the gate's map takes it)
        self.lidar = lidar
        self.on_scan: Callable[[Any], None] | None = None  # every new scan while moving (the gate's lidar map)
        self.scans_seen = 0
        # the turn check on lidar echoes only, with half the gate's side margin: hysteresis against what it allowed
        self._turn_gate = ObstacleGate(np.eye(4), footprint, replace(config, side_margin_m=config.side_margin_m / 2))

    def run(self, kind: str, amount: float, motion: Callable[[], Any]) -> tuple[Any, list[dict]]:
        """Run `motion()` (a blocking bridge call) while watching; returns its result and the interventions."""
        state = _Watch(self.clock())
        holder: dict = {}

        def drive() -> None:
            try:
                holder["result"] = motion()
            except BaseException as exc:  # noqa: BLE001 - re-raised on the caller's thread
                holder["error"] = exc
            finally:
                state.done.set()

        start_xy = self._odometry_xy()
        start_yaw = self._odometry_yaw()
        mover = threading.Thread(target=drive, name="monitored-motion", daemon=True)
        reader = threading.Thread(target=self._read_loop, args=(state, kind, amount, start_xy), name="monitor-frames",
                                  daemon=True)
        mover.start()
        reader.start()
        while not state.done.wait(WATCH_PERIOD_S):
            silent_s = self.clock() - state.last_frame_s
            if silent_s > self.config.camera_silence_s:
                self._stop(state, {"kind": "camera_silent", "silent_ms": round(silent_s * 1e3, 1),
                                   "detail": f"no frame for {silent_s * 1e3:.0f} ms during the {kind} "
                                             f"(bound {self.config.camera_silence_s * 1e3:.0f} ms): base stopped"})
            if self.lidar is not None and not state.stopped:
                self._note_pose(state)
                self._watch_lidar(state, kind, amount, start_xy, start_yaw)
            self._maybe_lift_cap(state)
        mover.join()
        self._maybe_lift_cap(state, end=True)
        reader.join(timeout=self.config.camera_silence_s + 1.0)
        if "error" in holder:
            raise holder["error"]
        return holder["result"], state.interventions

    # --- the frame reader ----------------------------------------------------------------------------------------
    def _read_loop(self, state: _Watch, kind: str, amount: float, start_xy: tuple[float, float] | None) -> None:
        next_read_s = self.clock()
        while not state.done.is_set():
            wait_s = next_read_s - self.clock()
            if wait_s > 0 and state.done.wait(wait_s):
                return
            next_read_s = self.clock() + self.min_period_s
            try:
                frame = self.source.read(self.config.camera_silence_s)
            except FrameTimeout:
                continue  # the watchdog on the caller's thread decides
            except EndOfStream:
                return
            if state.done.is_set():
                return
            captured = self.capture_time(frame) if self.capture_time is not None else None
            state.last_frame_s = self.clock() if captured is None else min(float(captured), self.clock())
            self.frames_seen += 1
            try:
                frame.require_depth()
            except FrameError:
                continue  # no depth in this frame: like no frame, the silence bound covers it
            state.last_depth_s = state.last_frame_s
            if kind == "forward" and not state.stopped:
                self._check_zones(state, frame, amount, start_xy)
            if self.on_frame is not None:
                self.on_frame(frame)

    def _check_zones(self, state: _Watch, frame: Any, amount: float, start_xy: tuple[float, float] | None) -> None:
        pts = depth_points_base(frame, self.T_base_cam, self.config.pixel_stride)
        self._check_points(state, pts, self.config.min_depth_points, amount, start_xy, frame.stamp_s, "depth")

    def _check_points(self, state: _Watch, pts: np.ndarray, need: int, amount: float,
                      start_xy: tuple[float, float] | None, stamp_s: float, source: str) -> None:
        """The stop and slow zones ahead of the bumper, on base-frame points of one source."""
        c, f = self.config, self.footprint
        keep = (pts[:, 2] > c.floor_clearance_m) & (pts[:, 2] < f.height_m)
        keep &= (pts[:, 1] <= f.left_m + c.side_margin_m) & (pts[:, 1] >= -f.right_m - c.side_margin_m)
        ahead = pts[keep, 0] - f.front_m
        ahead = ahead[ahead > -0.05]
        remaining = amount - self._travelled(start_xy)
        stop_reach = min(self.stop_zone_m, max(0.0, remaining) + c.stop_distance_m - 0.05)
        in_stop = np.sort(ahead[ahead <= stop_reach])
        if in_stop.size >= need:
            nearest = float(max(in_stop[need - 1], 0.0))
            self._stop(state, {"kind": "stop_zone", "source": source, "nearest_m": round(nearest, 3),
                               "frame_stamp_s": stamp_s,
                               "detail": f"obstacle {nearest:.2f} m from the bumper in the {self.stop_zone_m:.2f} m "
                                         f"stop zone during the forward ({source}): base stopped"})
            return
        in_slow = ahead[(ahead <= self.slow_zone_m) & (ahead <= max(0.0, remaining) + c.stop_distance_m - 0.05)]
        if in_slow.size >= need:
            nearest = float(max(np.sort(in_slow)[need - 1], 0.0))
            self._slow(state, source, nearest)

    # --- the slow zone ----------------------------------------------------------------------------------------------
    def _slow(self, state: _Watch, source: str, nearest_m: float) -> None:
        now = self.clock()
        with state.lock:
            state.slow_seen_s[source] = now
            if state.slowed or state.stopped:
                return
            state.slowed, state.slowed_since_s = True, now
        set_cap = getattr(self.base, "set_speed_cap", None)
        cap = set_cap(self.config.slow_ratio * self.max_linear_mps) if set_cap is not None else None
        state.capped = cap is not None
        what = (f"speed capped at {cap:.2f} m/s" if cap is not None
                else "this base cannot cap a running motion's speed, so only the stop zone acts")
        state.interventions.append({
            "kind": "slow_zone", "source": source, "t_s": now, "nearest_m": round(nearest_m, 3),
            "applied": cap is not None, "cap_mps": cap,
            "detail": f"obstacle {nearest_m:.2f} m from the bumper in the {self.slow_zone_m:.2f} m slow zone "
                      f"({source}): {what}"})

    def _maybe_lift_cap(self, state: _Watch, end: bool = False) -> None:
        now = self.clock()
        with state.lock:
            if not state.slowed:
                return
            if not end and any(now - t <= self.config.slow_clear_s for t in state.slow_seen_s.values()):
                return
            state.slowed = False
            slowed_s = now - state.slowed_since_s
        if state.capped:
            self.base.set_speed_cap(None)
            state.capped = False
        state.interventions.append({
            "kind": "slow_zone_clear", "t_s": now, "slowed_s": round(slowed_s, 3), "at_end": end,
            "detail": (f"motion ended after {slowed_s:.2f} s in the slow zone" if end else
                       f"slow zone clear for {self.config.slow_clear_s:.2f} s after {slowed_s:.2f} s: speed cap "
                       "lifted")})

    # --- the lidar ------------------------------------------------------------------------------------------------
    def _watch_lidar(self, state: _Watch, kind: str, amount: float, start_xy: tuple[float, float] | None,
                     start_yaw: float | None) -> None:
        try:
            got = self.lidar.latest()
        except LidarError as exc:
            self._stop(state, {"kind": "lidar_silent", "detail": f"{exc} during the {kind}: base stopped"})
            return
        if got.stamp_s <= state.last_scan_s:
            return
        period_s = min(max(got.stamp_s - state.last_scan_s, 0.05), 0.3)  # the first scan: its end stands for it
        state.last_scan_s = got.stamp_s
        self.scans_seen += 1
        pose = self._pose_at(state, got.stamp_s - 0.5 * period_s if period_s < 0.3 else got.stamp_s)
        if self.on_scan is not None:
            self.on_scan(got, pose)
        if kind == "forward":
            pts = got.points_base
            now_xy = self._odometry_xy()
            if pose is not None and now_xy is not None:  # nearer now by what was driven since the scan
                pts = pts - np.array([math.hypot(now_xy[0] - pose[0], now_xy[1] - pose[1]), 0.0, 0.0])
            self._check_points(state, pts, self.config.min_lidar_points, amount, start_xy, got.stamp_s, "lidar")
            return
        turned = 0.0
        yaw = pose[2] if pose is not None else None
        if yaw is not None and start_yaw is not None:
            turned = math.atan2(math.sin(yaw - start_yaw), math.cos(yaw - start_yaw))
        remaining = amount - turned
        if remaining * amount <= 0:
            return
        ev = self._turn_gate.evidence(None, lidar_points_base=got.points_base)
        decision = self._turn_gate.check_turn(remaining, None, evidence=ev)
        if decision.shortened:
            self._stop(state, {"kind": "stop_zone", "source": "lidar", "frame_stamp_s": got.stamp_s,
                               "detail": f"lidar echoes in the rest of the turn ({math.degrees(remaining):+.0f} deg "
                                         f"left; {decision.reason}): base stopped"})

    def _note_pose(self, state: _Watch) -> None:
        try:
            x, y, yaw, stamp = self.base.pose()
        except Exception:  # noqa: BLE001 - no odometry: scans are taken at the newest pose there is
            return
        if not state.poses or stamp > state.poses[-1][0]:
            state.poses.append((float(stamp), float(x), float(y), float(yaw)))

    @staticmethod
    def _pose_at(state: _Watch, t_s: float) -> tuple[float, float, float] | None:
        """Odometry (x, y, yaw) at monotonic time `t_s`, interpolated between the samples of this motion."""
        if not state.poses:
            return None
        earlier = [p for p in state.poses if p[0] <= t_s]
        later = [p for p in state.poses if p[0] > t_s]
        if not earlier or not later:
            p = earlier[-1] if earlier else later[0]
            return p[1], p[2], p[3]
        (t0, x0, y0, a0), (t1, x1, y1, a1) = earlier[-1], later[0]
        w = (t_s - t0) / (t1 - t0)
        da = math.atan2(math.sin(a1 - a0), math.cos(a1 - a0))
        return x0 + w * (x1 - x0), y0 + w * (y1 - y0), a0 + w * da

    def _stop(self, state: _Watch, what: dict) -> None:
        with state.lock:
            if state.stopped:
                return
            state.stopped = True
        t = self.clock()
        self.base.stop()
        what = {**what, "t_s": t, "stop_sent_s": self.clock()}
        state.interventions.append(what)
        log.warning("collision monitor: %s", what["detail"])

    # --- odometry ------------------------------------------------------------------------------------------------
    def _odometry_xy(self) -> tuple[float, float] | None:
        try:
            x, y, _, _ = self.base.pose()
            return x, y
        except Exception:  # noqa: BLE001 - no odometry yet: the zones use the whole planned distance
            return None

    def _odometry_yaw(self) -> float | None:
        try:
            return float(self.base.pose()[2])
        except Exception:  # noqa: BLE001 - no odometry: the whole turn is checked
            return None

    def _travelled(self, start_xy: tuple[float, float] | None) -> float:
        now = self._odometry_xy() if start_xy is not None else None
        return 0.0 if now is None or start_xy is None else math.hypot(now[0] - start_xy[0], now[1] - start_xy[1])


class _Watch:
    """Shared state of one watched motion."""

    def __init__(self, now_s: float) -> None:
        self.done = threading.Event()
        self.lock = threading.Lock()
        self.last_frame_s = now_s
        self.last_depth_s = now_s
        self.stopped = False
        self.slowed = False
        self.capped = False
        self.slowed_since_s = 0.0
        self.slow_seen_s: dict[str, float] = {}
        self.last_scan_s = -math.inf
        self.poses: deque = deque(maxlen=100)  # (stamp, x, y, yaw) odometry samples while a lidar watches
        self.interventions: list[dict] = []
