"""`LocalObstacleMap`: the gate's own short-term memory of obstacle points, for what the camera cannot see now.

The model memory's points are one per image patch, too sparse to show a box beside the robot, and they follow the
compat profile's frames. The gate needs denser evidence around the body: the blind zone in front of the bumper and the
sides a turn sweeps. So every decision frame's depth obstacle points (between the floor clearance and the body's
height, within `radius_m` of the robot) are put into the world frame with the frame's pose and kept as voxels of
`voxel_m`, each with the capture time it was last seen. A kept voxel that a new frame sees through (it projects into
the image in front of the measured depth, by more than `clear_margin_m` plus 2 % of the depth) is cleared at once: an
object that moved out of view of nothing. One not seen again for `keep_s` seconds is dropped (what moved while out of
view leaves its old points only that long), and so is one farther than `radius_m` from the robot.
The collision monitor's frames during a motion go in too, placed with the odometry read when each arrives (at
0.8 m/s a frame 30 ms old is placed 2.4 cm off): they show the sides while the robot turns and an object's near
parts while it approaches, before they fall into the blind zone.

Retention is by time, not by frame count: the monitor adds frames at camera rate, so a count of frames would forget
an object seen on the way in after a second or two of driving, just when it is beside the body a turn will sweep.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from runtime.frames import Frame
from runtime.safety.config import SafetyConfig
from runtime.safety.footprint import Footprint
from runtime.safety.gate import UNALIGNED_DEPTH, depth_points_base

_OFFSET = 1 << 20  # voxel indices are packed into one int64 key, 21 bits per axis (+-5 km at 5 cm)


def _pack(keys: np.ndarray) -> np.ndarray:
    k = keys.astype(np.int64) + _OFFSET
    return (k[:, 0] << 42) | (k[:, 1] << 21) | k[:, 2]


def _unpack(packed: np.ndarray) -> np.ndarray:
    mask = (1 << 21) - 1
    return np.stack([(packed >> 42) & mask, (packed >> 21) & mask, packed & mask], axis=1) - _OFFSET


def _merge(keys: np.ndarray, seen_s: np.ndarray, new: np.ndarray, stamp_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Sorted unique `keys` with their last-seen times, and sorted unique `new` keys seen at `stamp_s`: the union,
    sorted, each key with its latest sighting. Two sorted arrays merge in O(n) (a search and an insert), where a sort
    of their concatenation by (key, time) would be O(n log n) on every frame."""
    at = np.searchsorted(keys, new)
    found = at < keys.size
    found[found] = keys[at[found]] == new[found]
    seen_s = seen_s.copy()
    seen_s[at[found]] = np.maximum(seen_s[at[found]], stamp_s)
    fresh = ~found
    return np.insert(keys, at[fresh], new[fresh]), np.insert(seen_s, at[fresh], stamp_s)


def _depth_view(frame: Frame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(depth_m, K, T_cam_depth) of the depth image the safety layers use: the unaligned one where the frame has it."""
    unaligned = frame.extras.get(UNALIGNED_DEPTH) if frame.extras else None
    if unaligned is None:
        return frame.depth_m, frame.K, np.eye(4)
    depth_m, K, T_color_depth = unaligned
    return depth_m, K, np.asarray(T_color_depth, dtype=np.float64)


def _nearest_depth(depth_m: np.ndarray) -> np.ndarray:
    """The nearest valid depth in a 5x5 window around each pixel (inf: none): a thin post's voxel that projects a
    pixel beside the post onto the wall behind it is not taken as seen through. Beyond the image's edge is unknown,
    like a hole (OpenCV's default border for erode is FLT_MAX, a finite depth: holes along a Kinect's edge would clear
    what they hide)."""
    depth = np.where(depth_m > 0, depth_m, np.float32(np.inf)).astype(np.float32)
    return cv2.erode(depth, np.ones((5, 5), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=np.inf)


@dataclass(frozen=True)
class MapFrame:
    """One frame's contribution to a `LocalObstacleMap` (`frame_part`): its packed voxel keys (sorted, unique), its
    capture time and pose, and where made ahead, its see-through depth image (`_nearest_depth`)."""

    frame: Frame
    stamp_s: float
    T_world_base: np.ndarray
    new: np.ndarray
    nearest_m: np.ndarray | None = None


@dataclass(frozen=True)
class MapState:
    """A `LocalObstacleMap`'s contents after one more frame (`applied`), and the map's version it was made from."""

    version: int
    keys: np.ndarray
    seen_s: np.ndarray
    newest_s: float


class LocalObstacleMap:
    """World-frame obstacle voxels seen in the last `keep_s` seconds within `radius_m` of the robot."""

    def __init__(self, T_base_cam: np.ndarray, footprint: Footprint, config: SafetyConfig, voxel_m: float = 0.05,
                 keep_s: float = 30.0, radius_m: float = 4.0, clear_margin_m: float = 0.1) -> None:
        self.T_base_cam = np.asarray(T_base_cam, dtype=np.float64)
        self.footprint, self.config = footprint, config
        self.voxel_m, self.keep_s, self.radius_m, self.clear_margin_m = voxel_m, keep_s, radius_m, clear_margin_m
        self._keys = np.zeros(0, np.int64)  # packed voxel index, sorted and unique
        self._seen_s = np.zeros(0, np.float64)  # capture time each voxel was last seen
        self._newest_s = -math.inf
        self.version = 0  # one more at every change (`commit`)

    def __len__(self) -> int:
        return int(self._keys.size)

    def add(self, frame: Frame, depth_base: np.ndarray | None = None) -> int:
        """Add `frame`'s obstacle points (it needs `T_world_base`); returns how many voxels it showed.
        `depth_base`: the frame's depth points in the base frame where the caller has them (`depth_points_base`
        with this map's `T_base_cam` and stride), so the gate and the map deproject a frame once."""
        part = self.frame_part(frame, depth_base)
        return 0 if part is None else self.apply(part)

    def frame_part(self, frame: Frame, depth_base: np.ndarray | None = None,
                   eager: bool = False) -> MapFrame | None:
        """What `frame` brings to the map, from the frame alone (None without a pose or a finite stamp): it reads
        no kept voxel, so it can be made on another thread ahead of the `apply` that changes the map. `eager`: make
        the see-through test's depth image now too (otherwise `apply` makes it when a kept voxel needs it)."""
        if frame.T_world_base is None or not math.isfinite(frame.stamp_s):
            return None
        pts = depth_base if depth_base is not None else depth_points_base(frame, self.T_base_cam,
                                                                          self.config.pixel_stride)
        keep = (pts[:, 2] > self.config.floor_clearance_m) & (pts[:, 2] < self.footprint.height_m)
        keep &= np.hypot(pts[:, 0], pts[:, 1]) <= self.radius_m
        T = np.asarray(frame.T_world_base, dtype=np.float64)
        world = pts[keep] @ T[:3, :3].T + T[:3, 3]
        new = np.unique(_pack(np.floor(world / self.voxel_m)))
        return MapFrame(frame, float(frame.stamp_s), T, new, _nearest_depth(_depth_view(frame)[0]) if eager else None)

    def apply(self, part: MapFrame) -> int:
        """Change the map by one frame's `frame_part`: clear what it sees through, add its voxels, drop the old and
        the far ones; returns how many voxels it showed. Parts must be applied in the order of their frames."""
        self.commit(self.applied(part))
        return int(part.new.size)

    def applied(self, part: MapFrame) -> MapState:
        """The map `apply(part)` would make, without changing this one (so it can be made on another thread while
        nothing else changes the map, and `commit`ted later)."""
        version, keys, seen_s, newest_s = self.version, self._keys, self._seen_s, self._newest_s
        stamp, T, new = part.stamp_s, part.T_world_base, part.new
        newest_s = max(newest_s, stamp)
        if keys.size:
            see_through = self._seen_through(part, keys)
            keys, seen_s = keys[~see_through], seen_s[~see_through]
        keys, seen = _merge(keys, seen_s, new, stamp)
        live = seen >= newest_s - self.keep_s
        centres = (_unpack(keys) + 0.5) * self.voxel_m
        live &= np.hypot(centres[:, 0] - T[0, 3], centres[:, 1] - T[1, 3]) <= self.radius_m
        return MapState(version, keys[live], seen[live], newest_s)

    def commit(self, state: MapState) -> bool:
        """Make `state` (from `applied`) the map's; False (nothing changed) when the map changed since it was made."""
        if state.version != self.version:
            return False
        self._keys, self._seen_s, self._newest_s = state.keys, state.seen_s, state.newest_s
        self.version += 1  # after the arrays: a reader that saw the old version sees its arrays or a new version
        return True

    def _seen_through(self, part: MapFrame, keys: np.ndarray) -> np.ndarray:
        """Mask of the voxels `keys` that the part's frame shows free space at: in the image, in front of its valid
        depth (the depth stream before alignment where the frame has it, as `depth_points_base` adds from)."""
        depth_m, K, T_cam_depth = _depth_view(part.frame)
        T_cam_world = np.linalg.inv(part.T_world_base @ self.T_base_cam @ T_cam_depth)
        p = self._centres(keys).astype(np.float64) @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
        z = p[:, 2]
        out = np.zeros(len(p), bool)
        front = z > 0.05
        u = np.full(len(p), -1, np.int64)
        v = np.full(len(p), -1, np.int64)
        u[front] = np.round(K[0, 0] * p[front, 0] / z[front] + K[0, 2]).astype(np.int64)
        v[front] = np.round(K[1, 1] * p[front, 1] / z[front] + K[1, 2]).astype(np.int64)
        inside = front & (u >= 0) & (u < depth_m.shape[1]) & (v >= 0) & (v < depth_m.shape[0])
        if not inside.any():
            return out
        nearest = part.nearest_m if part.nearest_m is not None else _nearest_depth(depth_m)
        measured = nearest[v[inside], u[inside]].astype(np.float64)
        zi = z[inside]
        finite = np.isfinite(measured)  # a hole (inf) shows nothing: never free space
        clear = np.zeros(len(measured), bool)
        clear[finite] = zi[finite] < measured[finite] - self.clear_margin_m - 0.02 * measured[finite]
        out[inside] = clear
        return out

    def points_world(self) -> np.ndarray:
        """The centres of all kept voxels, Nx3 world frame."""
        return self._centres(self._keys)

    def _centres(self, keys: np.ndarray) -> np.ndarray:
        return ((_unpack(keys) + 0.5) * self.voxel_m).astype(np.float32)
