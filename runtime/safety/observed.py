"""Turns into the unknown: which floor cells around the robot some depth frame has shown, and the turn check on them.

A turn in place sweeps space beside and behind the body that the camera, looking ahead, may never have shown: at
start, or after backing into a corner. The obstacle gate can only stop a turn for what was seen, so on a robot with no
2D lidar a turn is also checked against `ObservedFloor`: world-frame cells of `cell_m` in which a depth frame put a
point (floor or obstacle, below the body's height), plus the cells under the body wherever it has stood (nothing else
can be there). A turn stops at the last whole turn step before its swept footprint (grown by the side margin, less
the body's current footprint) covers `MIN_UNSEEN_SAMPLES` sample points in unobserved cells; `[safety]
accept_unobserved_turns = true` says the operator keeps the space around the body clear instead. With a lidar the
turn is checked against the scan's whole circle, and this check is not used.
"""

from __future__ import annotations

import math

import numpy as np

from runtime.frames import Frame
from runtime.safety.gate import (
    TURN_SAMPLE_RAD,
    GateDecision,
    ObstacleGate,
    coarser_points,
    depth_points_base,
    shortened_turn,
)

_OFFSET = 1 << 30
SAMPLE_M = 0.05
MIN_UNSEEN_SAMPLES = 3


def _pack(cells: np.ndarray) -> np.ndarray:
    c = cells.astype(np.int64) + _OFFSET
    return (c[:, 0] << 32) | c[:, 1]


class ObservedFloor:
    """World (x, y) cells within `radius_m` of the robot that some frame has shown, or the body has stood on."""

    def __init__(self, gate: ObstacleGate, cell_m: float = 0.1, radius_m: float = 5.0) -> None:
        self.gate, self.cell_m, self.radius_m = gate, cell_m, radius_m
        self._keys = np.zeros(0, np.int64)
        self.version = 0  # one more at every change (`commit`)

    def __len__(self) -> int:
        return int(self._keys.size)

    def _merge(self, xy_world: np.ndarray, centre_xy: np.ndarray) -> None:
        """The cells of world (x, y) points into the map; cells farther than `radius_m` from `centre_xy` are
        dropped."""
        self._merge_keys(self._keys_of(xy_world), centre_xy)

    def _keys_of(self, xy_world: np.ndarray) -> np.ndarray:
        return np.unique(_pack(np.floor(xy_world / self.cell_m)))

    def _merge_keys(self, keys: np.ndarray, centre_xy: np.ndarray) -> None:
        """Sorted unique cell `keys` into the map; cells farther than `radius_m` from `centre_xy` are dropped."""
        self.commit(self.applied((keys, centre_xy)))

    def applied(self, part: tuple[np.ndarray, np.ndarray]) -> tuple[int, np.ndarray]:
        """(this map's version, the cells `apply(part)` would make), without changing the map (so it can be made on
        another thread while nothing else changes it, and `commit`ted later)."""
        version, kept = self.version, self._keys
        keys, centre_xy = part
        at = np.searchsorted(kept, keys)  # two sorted arrays: their union by a search and an insert, O(n)
        found = at < kept.size
        found[found] = kept[at[found]] == keys[found]
        merged = np.insert(kept, at[~found], keys[~found])
        cells = np.stack([(merged >> 32) - _OFFSET, (merged & 0xFFFFFFFF) - _OFFSET], axis=1)
        centres = (cells + 0.5) * self.cell_m
        return version, merged[np.hypot(*(centres - centre_xy).T) <= self.radius_m]

    def commit(self, state: tuple[int, np.ndarray]) -> bool:
        """Make `state` (from `applied`) the map's; False (nothing changed) when the map changed since."""
        if state[0] != self.version:
            return False
        self._keys = state[1]
        self.version += 1
        return True

    def add(self, frame: Frame, depth_grid: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """The cells `frame`'s depth points fall in (it needs `T_world_base`), and the body's cells at its pose.
        `depth_grid`: `depth_points_grid(frame)` at the gate's stride where the caller made it (every other of its
        points in each direction are this map's, so the frame is not deprojected again)."""
        part = self.frame_part(frame, depth_grid)
        if part is not None:
            self.apply(part)

    def frame_part(self, frame: Frame, depth_grid: tuple[np.ndarray, np.ndarray] | None = None,
                   ) -> tuple[np.ndarray, np.ndarray] | None:
        """What `add` puts in, from the frame alone (no map state, so made on another thread ahead of `apply`):
        (sorted unique cell keys, the robot's world (x, y)); None without a pose."""
        if frame.T_world_base is None:
            return None
        g = self.gate
        if depth_grid is not None:
            pts = coarser_points(*depth_grid, 2)
        else:
            pts = depth_points_base(frame, g.T_base_cam, 2 * g.config.pixel_stride)
        pts = pts[(pts[:, 2] < g.footprint.height_m) & (np.hypot(pts[:, 0], pts[:, 1]) <= self.radius_m)]
        T = np.asarray(frame.T_world_base, dtype=np.float64)
        world = pts[:, :2] @ T[:2, :2].T + T[:2, 3]
        xy = np.concatenate([world, self._body_world(T)])
        return self._keys_of(xy), T[:2, 3]

    def apply(self, part: tuple[np.ndarray, np.ndarray]) -> None:
        """One frame's `frame_part` into the map (in the order of the frames)."""
        self._merge_keys(*part)

    def _body_world(self, T_world_base: np.ndarray) -> np.ndarray:
        body = _body_samples(self.gate, 0.0)
        return body @ T_world_base[:2, :2].T + T_world_base[:2, 3]

    def unobserved(self, xy_world: np.ndarray) -> np.ndarray:
        """Mask of world (x, y) points whose cell no frame has shown. The kept keys are sorted: a binary search
        each (a turn check asks this for every sample heading: `np.isin` sorted both sides every time)."""
        keys = _pack(np.floor(np.asarray(xy_world) / self.cell_m))
        at = np.searchsorted(self._keys, keys)
        found = at < self._keys.size
        found[found] = self._keys[at[found]] == keys[found]
        return ~found


def _body_samples(gate: ObstacleGate, margin_m: float) -> np.ndarray:
    f = gate.footprint
    xs = np.arange(-f.rear_m - margin_m, f.front_m + margin_m + 1e-9, SAMPLE_M)
    ys = np.arange(-f.right_m - margin_m, f.left_m + margin_m + 1e-9, SAMPLE_M)
    gx, gy = np.meshgrid(xs, ys)
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


def check_turn_observed(gate: ObstacleGate, angle_rad: float, observed: ObservedFloor,
                        T_world_base: np.ndarray) -> GateDecision:
    """How far the robot may turn before its swept footprint reaches floor no frame has shown."""
    if abs(angle_rad) < 1e-9:
        return GateDecision("turn", angle_rad, angle_rad, None, "")
    m = gate.config.side_margin_m
    body = _body_samples(gate, m)
    T = np.asarray(T_world_base, dtype=np.float64)
    n = max(1, math.ceil(abs(angle_rad) / TURN_SAMPLE_RAD))
    blocked_at = None
    for phi in np.linspace(0.0, angle_rad, n + 1)[1:]:
        c, s = math.cos(phi), math.sin(phi)
        turned = body @ np.array([[c, s], [-s, c]])  # the grown body's samples at heading phi, base frame
        new = turned[~gate.footprint.inside(turned, m)]
        if int(observed.unobserved(new @ T[:2, :2].T + T[:2, 3]).sum()) >= MIN_UNSEEN_SAMPLES:
            blocked_at = float(phi)
            break
    if blocked_at is None:
        return GateDecision("turn", angle_rad, angle_rad, None, "")
    allowed, what = shortened_turn(angle_rad, blocked_at, gate.turn_step_rad)
    why = (f"unobserved space in the turn's sweep at {math.degrees(blocked_at):+.0f} deg (no frame has shown that "
           f"floor; [safety] accept_unobserved_turns = true if it is kept clear): {what}")
    return GateDecision("turn", angle_rad, allowed, None, why)
