"""Obstacle gate: before a motion, check the path that will be driven, and shorten or refuse it.

A motion is a turn in place, then a straight forward drive in the new heading. The gate checks both parts against the
robot's `Footprint`:

- the turn: the footprint (grown by the side margin) is rotated in steps of at most 2 degrees from 0 to the turn
  angle; the turn stops at the last whole turn step before the first pose that touches evidence. A rectangle turning
  in place sweeps up to the circle of its farthest corner (`Footprint.swept_radius_m`), so only points inside that
  circle are examined;
- the forward part, in the post-turn heading: the footprint swept along the path, i.e. the corridor from the bumper
  to `distance + stop_distance` ahead of it, as wide as the body plus the margins, between the floor clearance and the
  body's height. The distance allowed leaves `stop_distance_m` between bumper and the nearest obstacle.

Evidence is the current depth image (deprojected with the frame's own K and `T_base_cam`) and the memory's points,
which cover what the camera cannot see now (the blind zone in front of the bumper, the sides a turn sweeps), and,
on a robot with a 2D lidar, the lidar's recent echoes all around the body (`runtime/safety/scan_map.py`). A region
counts as occupied with `min_depth_points` depth hits, `min_memory_points` memory points or `min_lidar_points` echoes.
Points already inside the body at the current pose are ignored: they are stale (the memory of an object that moved)
or noise, and a contact there is not something a motion could avoid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from runtime.errors import ConfigError
from runtime.frames import Frame
from runtime.safety.config import SafetyConfig
from runtime.safety.footprint import Footprint

ROUNDING_SLACK_M = 0.005  # the bridge's distance tolerance absorbs depth quantisation
TURN_SAMPLE_RAD = math.radians(2.0)
TURN_BLOCK = 1 << 18  # point-headings tested in one pass of a turn check (a few MB of temporaries)
REACH_SLACK_M = 0.05  # beyond float32 rounding of world points far from the origin


@dataclass(frozen=True)
class GateDecision:
    """What the gate allows: `allowed` has the sign of `requested` and |allowed| <= |requested| (metres or radians);
    `reason` says why it was shortened ("" when not). `nearest_obstacle_m` is from the bumper (forward checks)."""

    kind: str
    requested: float
    allowed: float
    nearest_obstacle_m: float | None
    reason: str

    @property
    def shortened(self) -> bool:
        return abs(self.allowed) < abs(self.requested) - 1e-9

    @property
    def requested_m(self) -> float:
        return self.requested

    @property
    def allowed_m(self) -> float:
        return self.allowed


@dataclass
class Evidence:
    """Obstacle points in the base frame (height-filtered, outside the body now): depth hits, memory points and
    lidar echoes."""

    depth: np.ndarray  # Nx2 (x, y)
    memory: np.ndarray  # Mx2
    lidar: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # Lx2


class ObstacleGate:
    """Checks turns and forward motions against depth and memory points, for one body and one `SafetyConfig`."""

    def __init__(self, T_base_cam: np.ndarray, footprint: Footprint | None = None, config: SafetyConfig | None = None,
                 step_m: float = 0.0, turn_step_rad: float = 0.0) -> None:
        self.T_base_cam = np.asarray(T_base_cam, dtype=np.float64)
        if self.T_base_cam.shape != (4, 4):
            raise ConfigError(f"safety gate: T_base_cam must be 4x4, got {self.T_base_cam.shape}")
        self.footprint = footprint or Footprint()
        self.config = config or SafetyConfig()
        self.step_m = step_m  # when > 0, allowed distances are rounded down to whole steps
        self.turn_step_rad = turn_step_rad  # when > 0, allowed turns are rounded down to whole steps

    # --- evidence ------------------------------------------------------------------------------------------------
    def depth_points_base(self, frame: Frame) -> np.ndarray:
        """Valid depth pixels of `frame` as Nx3 points in the base frame."""
        return depth_points_base(frame, self.T_base_cam, self.config.pixel_stride)

    def evidence(self, frame: Frame | None, memory_points_world: np.ndarray | None = None,
                 T_world_base: np.ndarray | None = None, lidar_points_base: np.ndarray | None = None,
                 depth_base: np.ndarray | None = None, forward_m: float | None = None,
                 depth_xy: np.ndarray | None = None) -> Evidence:
        """Obstacle points around the robot now, from `frame`'s depth, the memory (world points) and the lidar.
        `depth_base`: `depth_points_base(frame)` where the caller made it already. `forward_m`: the longest forward
        these points will be checked for; memory points farther from the base than any check of a turn or of that
        forward can reach (`reach_radius_m`) are left out before the transform (a memory holds up to 1e6).
        `depth_xy`: `depth_obstacles(depth_base)` where the caller made it already (ahead, on another thread)."""
        if depth_xy is not None:
            depth = None
        elif depth_base is not None:
            depth = depth_base
        else:
            depth = self.depth_points_base(frame) if frame is not None else np.zeros((0, 3))
        memory = np.zeros((0, 3))
        if memory_points_world is not None and len(memory_points_world) and T_world_base is not None:
            T_base_world = np.linalg.inv(T_world_base)
            pts = np.asarray(memory_points_world)
            if forward_m is not None:
                pts = pts[_within(pts, np.asarray(T_world_base)[:3, 3], self.reach_radius_m(forward_m))]
            memory = pts.astype(np.float64) @ T_base_world[:3, :3].T + T_base_world[:3, 3]
        lidar = np.zeros((0, 3)) if lidar_points_base is None else np.asarray(lidar_points_base, dtype=np.float64)
        depth_xy = self._obstacles(depth) if depth_xy is None else depth_xy
        return Evidence(depth_xy, self._obstacles(memory), self._obstacles(lidar.reshape(-1, 3)))

    def depth_obstacles(self, depth_base: np.ndarray) -> np.ndarray:
        """`Evidence.depth` of base-frame depth points: (x, y) of those between the floor clearance and the body's
        height, outside the body now."""
        return self._obstacles(depth_base)

    def reach_radius_m(self, forward_m: float) -> float:
        """The farthest (3D) any check reaches from the base origin: the turn's swept circle or the corner of the
        forward corridor `forward_m` + stop distance past the bumper (in the plane: a turn keeps the distance), at
        up to the body's height, plus slack."""
        f, m = self.footprint, self.config.side_margin_m
        turn = math.hypot(max(f.front_m, f.rear_m) + m, max(f.left_m, f.right_m) + m)
        corridor = math.hypot(f.front_m + max(forward_m, 0.0) + self.config.stop_distance_m,
                              max(f.left_m, f.right_m) + m)
        height = max(abs(self.config.floor_clearance_m), f.height_m)
        return math.hypot(max(turn, corridor), height) + REACH_SLACK_M

    def _obstacles(self, pts: np.ndarray) -> np.ndarray:
        z = pts[:, 2]
        keep = (z > self.config.floor_clearance_m) & (z < self.footprint.height_m)
        xy = pts[keep, :2]
        return xy[~self.footprint.inside(xy)]

    # --- the turn ------------------------------------------------------------------------------------------------
    def check_turn(self, angle_rad: float, frame: Frame | None, memory_points_world: np.ndarray | None = None,
                   T_world_base: np.ndarray | None = None, evidence: Evidence | None = None) -> GateDecision:
        """How far the robot may turn in place now (radians, the sign of `angle_rad`)."""
        if abs(angle_rad) < 1e-9:
            return GateDecision("turn", angle_rad, angle_rad, None, "")
        ev = evidence or self.evidence(frame, memory_points_world, T_world_base)
        f, m = self.footprint, self.config.side_margin_m
        r = math.hypot(max(f.front_m, f.rear_m) + m, max(f.left_m, f.right_m) + m)  # the grown body's corner
        near_d = ev.depth[np.hypot(ev.depth[:, 0], ev.depth[:, 1]) <= r]
        near_m = ev.memory[np.hypot(ev.memory[:, 0], ev.memory[:, 1]) <= r]
        near_l = ev.lidar[np.hypot(ev.lidar[:, 0], ev.lidar[:, 1]) <= r]
        c = self.config
        if (len(near_d) < c.min_depth_points and len(near_m) < c.min_memory_points
                and len(near_l) < c.min_lidar_points):
            return GateDecision("turn", angle_rad, angle_rad, None, "")
        n = max(1, math.ceil(abs(angle_rad) / TURN_SAMPLE_RAD))
        phis = np.linspace(0.0, angle_rad, n + 1)[1:]
        blocked_at = None
        # headings per pass: bounded memory
        block = max(1, TURN_BLOCK // max(1, len(near_d) + len(near_m) + len(near_l)))
        for lo in range(0, n, block):
            some = phis[lo : lo + block]
            occupied = ((self._inside_at(near_d, some).sum(axis=1) >= c.min_depth_points)
                        | (self._inside_at(near_m, some).sum(axis=1) >= c.min_memory_points)
                        | (self._inside_at(near_l, some).sum(axis=1) >= c.min_lidar_points))
            if occupied.any():
                blocked_at = float(some[np.argmax(occupied)])
                break
        if blocked_at is None:
            return GateDecision("turn", angle_rad, angle_rad, None, "")
        allowed, what = shortened_turn(angle_rad, blocked_at, self.turn_step_rad)
        why = f"obstacle inside the turn's swept circle (r {r:.2f} m) at {math.degrees(blocked_at):+.0f} deg: {what}"
        return GateDecision("turn", angle_rad, allowed, None, why)

    def _inside_at(self, xy: np.ndarray, phis: np.ndarray) -> np.ndarray:
        """[len(phis), len(xy)] mask: which points are inside the grown body turned by each of `phis`. All headings
        in one pass (each point's arithmetic as one heading at a time did it: the same products and sums)."""
        c = np.array([math.cos(p) for p in phis])[:, None]
        s = np.array([math.sin(p) for p in phis])[:, None]
        x, y = xy[None, :, 0], xy[None, :, 1]
        rotated = np.stack([(c * x + s * y).ravel(), (-s * x + c * y).ravel()], axis=1)  # into the turned body
        return self.footprint.inside(rotated, self.config.side_margin_m).reshape(len(phis), len(xy))

    # --- the forward part ----------------------------------------------------------------------------------------
    def check_forward(self, distance_m: float, frame: Frame | None, memory_points_world: np.ndarray | None = None,
                      T_world_base: np.ndarray | None = None, heading_rad: float = 0.0,
                      evidence: Evidence | None = None) -> GateDecision:
        """How far the robot may drive forward after turning by `heading_rad` (0: now, in its current heading)."""
        if distance_m <= 0:
            return GateDecision("forward", distance_m, distance_m, None, "")
        ev = evidence or self.evidence(frame, memory_points_world, T_world_base)
        nearest = self.nearest_ahead_m(ev, distance_m + self.config.stop_distance_m, heading_rad)
        if nearest is None:
            return GateDecision("forward", distance_m, distance_m, None, "")
        allowed = max(0.0, nearest - self.config.stop_distance_m)
        if self.step_m > 0:
            allowed = math.floor((allowed + ROUNDING_SLACK_M) / self.step_m) * self.step_m
        allowed = float(min(allowed, distance_m))
        if allowed >= distance_m:
            return GateDecision("forward", distance_m, distance_m, nearest, "")
        where = "ahead" if abs(heading_rad) < 1e-9 else f"ahead after the {math.degrees(heading_rad):+.0f} deg turn"
        why = (f"obstacle {nearest:.2f} m from the bumper {where}: "
               + (f"forward shortened {distance_m:.2f} -> {allowed:.2f} m" if allowed > 0 else "forward refused"))
        return GateDecision("forward", distance_m, allowed, nearest, why)

    def nearest_ahead_m(self, ev: Evidence, reach_m: float, heading_rad: float = 0.0) -> float | None:
        """Bumper-to-obstacle distance of the nearest occupied point in the corridor up to `reach_m` past the bumper
        (robust: the n-th nearest hit of each kind), or None when the corridor is clear."""
        best = None
        c = self.config
        for pts, need in ((ev.depth, c.min_depth_points), (ev.memory, c.min_memory_points),
                          (ev.lidar, c.min_lidar_points)):
            ahead = self._ahead_m(pts, reach_m, heading_rad)
            if ahead.size >= need:
                d = float(np.partition(ahead, need - 1)[need - 1])
                best = d if best is None else min(best, d)
        return best

    def _ahead_m(self, xy: np.ndarray, reach_m: float, heading_rad: float) -> np.ndarray:
        f, m = self.footprint, self.config.side_margin_m
        c, s = math.cos(heading_rad), math.sin(heading_rad)
        x = c * xy[:, 0] + s * xy[:, 1]
        y = -s * xy[:, 0] + c * xy[:, 1]
        ahead = x - f.front_m
        inside = (ahead > -f.length_m) & (ahead <= reach_m) & (y <= f.left_m + m) & (y >= -f.right_m - m)
        return np.maximum(ahead[inside], 0.0)


def shortened_turn(angle_rad: float, blocked_at_rad: float, turn_step_rad: float = 0.0) -> tuple[float, str]:
    """A turn of `angle_rad` whose sample at `blocked_at_rad` is blocked: the turn allowed (the last sample before
    it, rounded down to whole `turn_step_rad` when > 0; the sign of `angle_rad`, 0.0 when nothing is left) and what
    happened to it ("turn shortened +90 -> +40 deg" or "turn refused"). Every turn check stops a turn so."""
    safe = max(0.0, abs(blocked_at_rad) - TURN_SAMPLE_RAD)
    if turn_step_rad > 0:
        safe = math.floor(safe / turn_step_rad + 1e-6) * turn_step_rad
    allowed = math.copysign(min(safe, abs(angle_rad)), angle_rad) if safe > 0 else 0.0
    what = (f"turn shortened {math.degrees(angle_rad):+.0f} -> {math.degrees(allowed):+.0f} deg" if allowed
            else "turn refused")
    return allowed, what


def _within(pts_world: np.ndarray, centre: np.ndarray, radius_m: float) -> np.ndarray:
    """Mask of world points within `radius_m` of `centre` (3D: whatever way the world's axes point), computed in
    the points' own precision (no float64 copy of a large memory)."""
    d2 = np.zeros(len(pts_world), pts_world.dtype)
    for axis in range(3):
        d = pts_world[:, axis] - pts_world.dtype.type(centre[axis])
        d2 += d * d
    return d2 <= radius_m * radius_m


UNALIGNED_DEPTH = "depth_unaligned"  # Frame.extras key: (depth_m HxW, K_depth 3x3, T_color_depth 4x4)
_RAYS: dict[bytes, np.ndarray] = {}  # per camera, image size, stride and mount: each pixel's ray in the base frame


def _rays_base(K: np.ndarray, shape: tuple[int, int], stride: int, R_base_cam: np.ndarray) -> np.ndarray:
    """[h, w, 3] base-frame direction of each `stride`-th pixel at unit depth (z = 1 in the camera): a point at
    depth z is z * ray + t. Made once per camera, size, stride and mount (the gate and the monitor see the same)."""
    key = np.concatenate([np.asarray(K, np.float64).ravel(), np.asarray(R_base_cam, np.float64).ravel(),
                          [shape[0], shape[1], stride]]).tobytes()
    rays = _RAYS.get(key)
    if rays is None:
        v, u = np.mgrid[0 : shape[0] : stride, 0 : shape[1] : stride].astype(np.float64)
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        cam = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1)
        rays = cam @ np.asarray(R_base_cam, np.float64).T
        if len(_RAYS) >= 8:
            _RAYS.clear()
        _RAYS[key] = rays
    return rays


def depth_points_base(frame: Frame, T_base_cam: np.ndarray, stride: int = 1) -> np.ndarray:
    """Valid depth pixels of `frame` (every `stride`-th) as Nx3 points in the base frame.

    Where the source kept the depth image before its alignment to colour (`extras["depth_unaligned"]`: RealSense
    files and the live camera), that one is used: the D435's depth stream is about 79 degrees wide at 640x480 (87 at
    848x480) against the colour stream's 55, and alignment crops it to the colour view."""
    return depth_points_grid(frame, T_base_cam, stride)[0]


def depth_points_grid(frame: Frame, T_base_cam: np.ndarray, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """`depth_points_base` and the [h, w] mask of the `stride` grid's pixels they come from (row-major order), so a
    coarser grid's points can be taken from them (`coarser_points`) instead of deprojecting the frame again."""
    depth, K, T = frame.depth_m, frame.K, np.asarray(T_base_cam, dtype=np.float64)
    unaligned = frame.extras.get(UNALIGNED_DEPTH) if frame.extras else None
    if unaligned is not None:
        depth, K, T_color_depth = unaligned
        T = T @ np.asarray(T_color_depth, dtype=np.float64)
    rays = _rays_base(K, depth.shape, stride, T[:3, :3])
    depth = depth[::stride, ::stride]
    valid = depth > 0
    z = depth[valid].astype(np.float64)
    return rays[valid] * z[:, None] + T[:3, 3], valid


def coarser_points(points: np.ndarray, valid: np.ndarray, factor: int) -> np.ndarray:
    """Of `depth_points_grid`'s points at stride s, those at stride `factor` * s: the same pixels, the same values
    (a pixel's point depends on that pixel alone), without a second deprojection."""
    pick = np.zeros(valid.shape, bool)
    pick[::factor, ::factor] = True
    return points[pick[valid]]
