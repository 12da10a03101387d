"""`Driver`: turns one decided action into gated, monitored motions of the base.

Order of one action "turn by a, then forward by d":

1. the gate checks the turn (the footprint's swept circle) and the forward in the post-turn heading (depth and
   memory evidence of the decision's frame); a shortened turn refuses the forward, which was meant for the full turn;
2. the turn runs under the collision monitor (camera silence stops it);
3. after a turn, a frame captured after the base came to rest is read, and the forward is gated again on its depth
   (the post-turn corridor is mostly outside the pre-turn view) and on the memory, placed with the new pose;
4. the forward runs under the collision monitor (stop zone, slow zone, camera silence).

With a 2D lidar (the monitor's `lidar`), each check also takes the lidar's echoes, kept in the gate's lidar map in
the odometry frame (`ScanObstacleMap`, fed by every scan the monitor sees while moving): the turn is checked against
the whole circle. A stale or failed lidar refuses the motion. Without a lidar, a turn is also stopped short of floor no
frame has shown (`runtime/safety/observed.py`) unless `[safety] accept_unobserved_turns` is set.

The checks of one decision need the decision frame's depth points, and the gate's local map and observed floor with
that frame in. `prepare(frame)` makes them on the gate's worker thread while the networks decide on the same frame
(nothing changes the maps meanwhile: they change in `plan`, and by the monitor's frames during a motion); `plan`
joins that work and makes the maps it made the maps' (`commit`, made again if a map did change since), so the
decisions are those of making them in the plan. A frame whose action is a stop changes no map, as before.

A monitor stop latches the bridge; it is no fault of the base, so the driver `reset()`s it and the loop decides again
on a fresh frame. Gate reasons and interventions go into the step record.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from runtime.frames import Frame
from runtime.safety.collision_monitor import STOP_KINDS, CollisionMonitor
from runtime.safety.gate import GateDecision, ObstacleGate, depth_points_grid
from runtime.safety.local_map import LocalObstacleMap, MapFrame, MapState
from runtime.safety.observed import ObservedFloor, check_turn_observed
from runtime.safety.scan_map import ScanObstacleMap, T_from_pose
from runtime.sensors.lidar.scan import LidarError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FrameWork:
    """What the checks of one decision need from its frame alone (`Driver.frame_work`)."""

    grid: tuple[np.ndarray, np.ndarray]  # depth_points_grid at the gate's stride
    depth_xy: np.ndarray  # the gate's depth evidence
    local_map: MapFrame | None  # the frame's part of the local map (None: no pose)
    local_state: MapState | None  # the local map with that part (None: the map changed while it was made)
    observed: tuple[np.ndarray, np.ndarray] | None  # its part of the observed floor (None: not observing, no pose)
    observed_state: tuple[int, np.ndarray] | None  # the observed floor with it
    cpu_s: float  # the CPU time it took, on the thread that made it


def _applied(kept: Any, part: Any) -> Any:
    """`kept.applied(part)` (a local map or observed floor), or None when the map changed while it was made (a
    monitor frame placed late): the plan then applies the part itself."""
    version = kept.version
    try:
        state = kept.applied(part)
    except Exception:
        if kept.version != version:  # its arrays changed under it
            return None
        raise
    return state if kept.version == version else None


class Driver:
    """Gate + monitor + base for one step; `read_after(t)` returns a posed frame captured after monotonic time t."""

    def __init__(self, gate: ObstacleGate, base: Any | None, monitor: CollisionMonitor | None,
                 memory_points: Callable[[], Any], read_after: Callable[[float], Frame | None],
                 pose_of: Callable[[Frame], Frame] | None = None) -> None:
        self.gate, self.base, self.monitor = gate, base, monitor
        self.model_memory_points = memory_points
        self.read_after = read_after
        self.local_map = LocalObstacleMap(gate.T_base_cam, gate.footprint, gate.config)
        self.observed = ObservedFloor(gate)
        if monitor is not None and pose_of is not None:  # frames seen while moving, placed with odometry on arrival
            monitor.on_frame = self._add_moving_frame(pose_of)
        self.lidar = monitor.lidar if monitor is not None and base is not None else None
        self.scan_map = ScanObstacleMap(self.lidar.mount) if self.lidar is not None else None
        if self.lidar is not None:
            monitor.on_scan = self._add_scan
        # no lidar, turns not accepted into the unseen, and a base that moves (a dry run needs no map of what was seen)
        self.observing = base is not None and self.lidar is None and not gate.config.accept_unobserved_turns
        self._pool: ThreadPoolExecutor | None = None  # the gate's worker: one frame's work ahead of its plan
        self._ahead: tuple[Frame, Future] | None = None
        self.ahead_cpu_s = 0.0  # the worker's CPU time for the last plan's frame (0 when made in the plan)

    def frame_work(self, frame: Frame) -> FrameWork:
        """The decision frame's depth points (deprojected once for all), depth evidence and map parts."""
        t0 = time.thread_time()
        g = self.gate
        grid = depth_points_grid(frame, g.T_base_cam, g.config.pixel_stride)
        part = self.local_map.frame_part(frame, grid[0], eager=True)
        state = None if part is None else _applied(self.local_map, part)
        observed = self.observed.frame_part(frame, grid) if self.observing else None
        observed_state = None if observed is None else _applied(self.observed, observed)
        return FrameWork(grid, g.depth_obstacles(grid[0]), part, state, observed, observed_state,
                         time.thread_time() - t0)

    def prepare(self, frame: Frame) -> None:
        """Start `frame_work(frame)` on the gate's worker thread (while the networks decide on `frame`); a `plan` on
        the same frame joins it. It changes no map, so a frame whose plan never comes changes nothing."""
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="gate-ahead")
        self._ahead = (frame, self._pool.submit(self.frame_work, frame))

    def _work_for(self, frame: Frame) -> FrameWork:
        ahead, self._ahead = self._ahead, None
        if ahead is not None and ahead[0] is frame:
            work = ahead[1].result()  # its error, if any, raises here, as if made in the plan
            self.ahead_cpu_s = work.cpu_s
            return work
        self.ahead_cpu_s = 0.0
        return self.frame_work(frame)

    def close(self) -> None:
        """Stop the gate's worker thread (after the work queued on it)."""
        self._ahead = None
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def _add_moving_frame(self, pose_of: Callable[[Frame], Frame]) -> Callable[[Frame], None]:
        def add(frame: Frame) -> None:
            posed = pose_of(frame)
            grid = depth_points_grid(posed, self.gate.T_base_cam, self.gate.config.pixel_stride)  # deprojected once
            self.local_map.add(posed, grid[0])
            if self.observing:
                self.observed.add(posed, grid)

        return add

    def _odometry_T(self) -> np.ndarray | None:
        try:
            x, y, yaw, _ = self.base.pose()
        except Exception:  # noqa: BLE001 - no odometry yet: the scan alone, in the base frame
            return None
        return T_from_pose(x, y, yaw)

    def _add_scan(self, got: Any, pose: tuple[float, float, float] | None = None) -> None:
        """A scan seen while moving, placed with the odometry at its middle (`pose`, from the monitor)."""
        T = T_from_pose(*pose) if pose is not None else self._odometry_T()
        if T is not None:
            self.scan_map.add(got.scan, T)

    def lidar_points(self) -> np.ndarray | None:
        """Base-frame lidar evidence now (the map around the newest scan); `LidarError` when the lidar is stale."""
        if self.lidar is None:
            return None
        got = self.lidar.latest()
        T = self._odometry_T()
        if T is None:
            return got.points_base
        self.scan_map.add(got.scan, T)
        return self.scan_map.points_base(T)

    def memory_points(self) -> np.ndarray:
        """The gate's own recent obstacle points and the model memory's points, world frame."""
        local = self.local_map.points_world()
        model = self.model_memory_points()
        if model is None or not len(model):
            return local
        return np.concatenate([local, np.asarray(model, dtype=np.float32)])

    def plan(self, turn_rad: float, forward_m: float, frame: Frame) -> tuple[float, float, list[str]]:
        """Gate the whole action on the decision's frame: (allowed turn, allowed forward, reasons)."""
        reasons = []
        work = self._work_for(frame)  # made ahead by `prepare`, or now
        if work.local_map is not None and (work.local_state is None or not self.local_map.commit(work.local_state)):
            self.local_map.apply(work.local_map)  # the map changed since the work was made: once more on it
        try:
            lidar = self.lidar_points()
        except LidarError as exc:
            return 0.0, 0.0, [f"motion refused: {exc}"]
        ev = self.gate.evidence(frame, self.memory_points(), frame.T_world_base, lidar, work.grid[0],
                                forward_m=forward_m, depth_xy=work.depth_xy)
        turn = self.gate.check_turn(turn_rad, frame, evidence=ev)
        if turn.reason:
            reasons.append(turn.reason)
        if self.observing and work.observed is not None and (work.observed_state is None
                                                             or not self.observed.commit(work.observed_state)):
            self.observed.apply(work.observed)
        if self.observing and abs(turn.allowed) > 1e-9 and frame.T_world_base is not None:
            unseen = check_turn_observed(self.gate, turn.allowed, self.observed, frame.T_world_base)
            if unseen.reason:
                reasons.append(unseen.reason)
                turn = GateDecision("turn", turn_rad, unseen.allowed, None, unseen.reason)
        if turn.shortened and forward_m > 0:
            reasons.append("forward refused: it was meant for the full turn")
            return turn.allowed, 0.0, reasons
        fwd = self.gate.check_forward(forward_m, frame, heading_rad=turn.allowed, evidence=ev)
        if fwd.reason:
            reasons.append(fwd.reason)
        return turn.allowed, fwd.allowed, reasons

    def execute(self, plan: tuple[float, float, list[str]], record: Any) -> None:
        """Drive the motions `plan` allows, filling `record.gate`, `.motions` and `.safety`."""
        turn, forward, reasons = plan[0], plan[1], list(plan[2])
        record.gate_decisions = len(reasons)
        if self.base is None:
            record.gate = "; ".join(reasons)
            return
        if abs(turn) > 1e-9:
            result = self._run("turn", turn, record)
            if not result["ok"]:
                forward = 0.0
            elif forward > 0:
                fresh = self.read_after(time.monotonic())
                if fresh is None:
                    reasons.append("forward refused: no frame after the turn")
                    forward = 0.0
                else:
                    depth_base = depth_points_grid(fresh, self.gate.T_base_cam, self.gate.config.pixel_stride)[0]
                    self.local_map.add(fresh, depth_base)  # deprojected once for the map and the gate
                    try:
                        ev = self.gate.evidence(fresh, self.memory_points(), fresh.T_world_base, self.lidar_points(),
                                                depth_base, forward_m=forward)
                        again = self.gate.check_forward(forward, fresh, evidence=ev)
                    except LidarError as exc:
                        again = GateDecision("forward", forward, 0.0, None, f"forward refused: {exc}")
                    if again.reason:
                        reasons.append(again.reason + " (frame after the turn)")
                        record.gate_decisions += 1
                    forward = again.allowed
        if forward > 0:
            self._run("forward", forward, record)
        record.gate = "; ".join(reasons)
        for r in reasons:
            log.warning("safety gate: %s", r)

    def _run(self, kind: str, amount: float, record: Any) -> dict:
        move = self.base.turn if kind == "turn" else self.base.forward
        if self.monitor is None:
            result, interventions = move(amount), []
        else:
            result, interventions = self.monitor.run(kind, amount, lambda: move(amount))
        out = result.as_dict()
        record.motions.append(out)
        record.safety.extend(interventions)
        if any(i["kind"] in STOP_KINDS for i in interventions):
            out["bridge_reason"], out["reason"] = out["reason"], "monitor_stop"
            out["ok"] = False
            self._reset_after_monitor_stop(record)
        return out

    def _reset_after_monitor_stop(self, record: Any) -> None:
        """The monitor's stop latched the bridge; clear it (refused while a real fault persists)."""
        try:
            time.sleep(0.1)  # the stop's zero commands go out first
            self.base.reset()
        except Exception as exc:  # noqa: BLE001 - ResetRefused and link errors: the loop halts on the next motion
            record.safety.append({"kind": "reset_refused", "detail": str(exc), "t_s": time.monotonic()})
            log.error("reset after the monitor's stop refused: %s", exc)
