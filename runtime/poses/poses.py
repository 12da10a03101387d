"""Pose join: camera frames carry no pose, so an odometry history is interpolated at each frame stamp.

`PoseSource` holds (stamp_s, T_world_base) samples; `pose_at` interpolates (linear translation, slerp rotation) and
raises `PoseError` outside the history instead of extrapolating. `PoseJoin` wraps a `FrameSource` and sets
`T_world_cam = T_world_base(stamp) @ T_base_cam` on every frame. TUM pose files (`t tx ty tz qx qy qz qw`) are read
and written here too.
"""

from __future__ import annotations

import bisect
import math
import threading
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from runtime.errors import PoseError
from runtime.frames.checks import check_pose_tq
from runtime.frames.frame import Frame
from runtime.geometry.transforms import interpolate_pose, pose_tq_with_hint, tq_to_pose
from runtime.poses.stamps import text_to_ns
from runtime.sources.source import FrameSource


class PoseSource:
    """A time-ordered history of poses of one frame in another, e.g. odometry (T_world_base).

    Samples may be appended live (`add`, thread-safe); `max_samples` bounds the history for long runs.
    """

    def __init__(
        self,
        samples: Iterable[tuple[float, np.ndarray]] = (),
        name: str = "odometry",
        max_samples: int | None = None,
    ) -> None:
        self.name = name
        self.max_samples = max_samples
        self._stamps: list[float] = []
        self._poses: list[np.ndarray] = []
        self._lock = threading.Lock()
        for stamp_s, T in samples:
            self.add(stamp_s, T)

    def add(self, stamp_s: float, T: np.ndarray) -> None:
        """Append a sample; stamps must increase strictly."""
        T = np.asarray(T, dtype=np.float64)
        if T.shape != (4, 4):
            raise PoseError(f"{self.name}: pose at t={stamp_s} must be 4x4, got {T.shape}")
        if not (np.isfinite(T).all() and math.isfinite(stamp_s)):
            raise PoseError(f"{self.name}: pose at t={stamp_s} is not finite; drop that sample")
        with self._lock:
            if self._stamps and stamp_s <= self._stamps[-1]:
                raise PoseError(
                    f"{self.name}: pose stamps must increase, got {stamp_s} after {self._stamps[-1]}; "
                    "sort the odometry by time and drop duplicates"
                )
            self._stamps.append(float(stamp_s))
            self._poses.append(T)
            if self.max_samples is not None and len(self._stamps) > self.max_samples:
                del self._stamps[0], self._poses[0]

    def __len__(self) -> int:
        return len(self._stamps)

    @property
    def span_s(self) -> tuple[float, float] | None:
        """(first, last) stamp of the history, or None when it is empty."""
        with self._lock:
            return (self._stamps[0], self._stamps[-1]) if self._stamps else None

    def pose_at(self, stamp_s: float) -> np.ndarray:
        """Pose at `stamp_s`, interpolated between the neighbouring samples; exact samples are returned unchanged."""
        with self._lock:
            if not self._stamps:
                raise PoseError(f"{self.name}: no poses yet; start the odometry stream before the camera")
            first, last = self._stamps[0], self._stamps[-1]
            if not first <= stamp_s <= last:
                raise PoseError(
                    f"{self.name}: no pose at t={stamp_s:.6f} s, the history covers [{first:.6f}, {last:.6f}] s "
                    f"({len(self._stamps)} poses); poses are interpolated, never extrapolated: record odometry "
                    "for the whole sequence (or drop the frames outside it)"
                )
            i = bisect.bisect_left(self._stamps, stamp_s)
            if self._stamps[i] == stamp_s:
                return self._poses[i].copy()
            t0, t1 = self._stamps[i - 1], self._stamps[i]
            return interpolate_pose(self._poses[i - 1], self._poses[i], (stamp_s - t0) / (t1 - t0))


class OutsideHistory(PoseError):
    """A stamp before the first or after the last sample of a recorded history: the frame has no pose there."""


def history_from_ns(samples: list[tuple[int, np.ndarray]], name: str) -> PoseSource:
    """A `PoseSource` of recorded (stamp ns, T) samples in any order: sorted by stamp (stable, so of samples sharing a
    stamp the first recorded is kept and the others dropped), the way a bag's /tf or odometry arrives."""
    poses = PoseSource(name=name)
    last = None
    for ns, T in sorted(samples, key=lambda s: s[0]):
        if ns != last:
            poses.add(ns / 1e9, T)
            last = ns
    return poses


def pose_inside(poses: PoseSource, stamp_s: float) -> np.ndarray:
    """`poses.pose_at(stamp_s)`, or `OutsideHistory` (a short message a reader can log per skipped frame) when the
    stamp lies outside the history's span: recorded poses are interpolated, never extrapolated."""
    first, last = poses.span_s
    if not first <= stamp_s <= last:
        raise OutsideHistory(f"{poses.name}: t={stamp_s:.6f} s is outside [{first:.6f}, {last:.6f}] s")
    return poses.pose_at(stamp_s)


class PoseJoin(FrameSource):
    """A `FrameSource` that gives each frame of `source` its pose: T_world_cam = T_world_base(stamp) @ T_base_cam."""

    def __init__(self, source: FrameSource, poses: PoseSource, T_base_cam: np.ndarray) -> None:
        self.source = source
        self.poses = poses
        self.T_base_cam = np.asarray(T_base_cam, dtype=np.float64)
        if self.T_base_cam.shape != (4, 4):
            raise PoseError(f"T_base_cam must be 4x4, got {self.T_base_cam.shape}; set it in the robot config")
        self.name = f"{source.name}+{poses.name}"

    def read(self, timeout_s: float = 1.0) -> Frame:
        frame = self.source.read(timeout_s)
        T_world_base = self.poses.pose_at(frame.stamp_s)
        frame.T_world_base = T_world_base
        frame.T_world_cam = T_world_base @ self.T_base_cam
        return frame

    def close(self) -> None:
        self.source.close()


def format_pose_line(stamp: str, T: np.ndarray, hint: tuple | None = None) -> str:
    """One TUM trajectory line `t tx ty tz qx qy qz qw`; floats in repr form so they read back bit-exactly."""
    t, q = pose_tq_with_hint(T, hint)
    return " ".join([stamp, *(repr(float(v)) for v in (*t, *q))])


def read_pose_file(path: Path) -> list[tuple[str, np.ndarray]]:
    """Read a TUM trajectory file into (stamp text, 4x4) pairs; raises `PoseError` naming the file and line."""
    path = Path(path)
    if not path.exists():
        raise PoseError(f"{path}: pose file not found; check the path (a TUM trajectory, 't tx ty tz qx qy qz qw' "
                        f"per line)")
    out: list[tuple[str, np.ndarray]] = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            if len(parts) != 8:
                raise ValueError(f"{len(parts)} fields")
            values = [float(p) for p in parts[1:]]
            text_to_ns(parts[0])
        except ValueError as exc:
            raise PoseError(
                f"{path}:{lineno}: expected 't tx ty tz qx qy qz qw' (8 numbers), got {line!r} ({exc}); correct or "
                f"remove the line"
            ) from exc
        check_pose_tq(np.array(values[:3]), np.array(values[3:]), f"{path}:{lineno}", PoseError)
        out.append((parts[0], tq_to_pose(values[:3], values[3:])))
    return out
