"""Which way is up in a recording's world, and the rotation that makes it +z (`--world-up`).

The structure test (floor, walls, ceiling) and the zones assume a z-up world. Robot odometry is z-up by construction
(REP 103), but another tool's poses need not be: a SLAM trajectory starts wherever its first camera looked, a
motion-capture frame is wherever its calibration wand lay. `estimate_up` reads the first frames of a recording and
estimates the world's up from, in order of trust:

1. gravity, where the frames carry an accelerometer reading (`extras["accel_cam"]`, m/s^2 in the camera's optical
   frame; at rest it measures +g, pointing up);
2. the base's z axis, where the frames carry `T_world_base` (a base stands on the floor);
3. the scene: the camera's up (-y of the optical frame, or the base's z through a non-identity `T_base_cam`) averaged
   over the frames is a coarse prior (a hand-held camera is often pitched 30-50 degrees down at a desk), refined by
   the largest plane in the frames' depth whose normal lies within `PRIOR_CONE_DEG` of it: a floor or table top;
4. that prior alone, where no plane is found.

`WorldUpAlign` wraps a `FrameSource`: it reads the first frames ahead, estimates, and then, per `mode`: `z` trusts the
world (never estimates), `auto` rotates every pose about the horizontal axis taking the estimate to +z when it is
more than `TOLERANCE_DEG` off (and logs it), `refuse` raises `PoseError` naming `--world-up`. The live paths (a
camera on a base, the sim) never pass through here: their world is the odometry's.

TOLERANCE_DEG = 10: above what the estimate resolves on real data (the desk and floor of TUM fr1 disagree by ~5
degrees, a hand-held camera's mean up wanders as much), below the tilt that takes nearby floor out of the 8 cm floor
band of the structure test (sin 10 deg x 0.5 m = 8.7 cm).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from runtime.errors import EndOfStream, FrameError, PoseError
from runtime.frames.frame import Frame
from runtime.sources.source import FrameSource

log = logging.getLogger(__name__)

MODES = ("z", "auto", "refuse")
TOLERANCE_DEG = 10.0
WINDOW_FRAMES = 10  # frames read ahead for the estimate (a few seconds of a strided recording, 1/3 s at 30 fps)
PRIOR_CONE_DEG = 60.0  # a plane counts as floor/table when its normal is this close to the camera's up prior
PLANE_TOL_M = 0.02
MIN_PLANE_SHARE = 0.1  # of the sampled points
_Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class UpEstimate:
    """The world's estimated up (unit vector in world coordinates), how it was found, and its angle to +z."""

    up_world: np.ndarray
    method: str  # gravity | base | plane | camera
    frames: int

    @property
    def tilt_deg(self) -> float:
        return math.degrees(math.acos(float(np.clip(self.up_world @ _Z, -1.0, 1.0))))

    def as_dict(self) -> dict:
        return {"up_world": [round(float(v), 6) for v in self.up_world], "method": self.method,
                "frames": self.frames, "tilt_deg": round(self.tilt_deg, 3)}


def _unit(v: np.ndarray) -> np.ndarray | None:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-9 and math.isfinite(n) else None


def rotation_to_z(up_world: np.ndarray) -> np.ndarray:
    """4x4 `T_aligned_world`: the smallest rotation (about the horizontal axis up x z) taking `up_world` to +z."""
    up = _unit(np.asarray(up_world, dtype=np.float64))
    if up is None:
        raise PoseError(f"world up {up_world!r} has no direction")
    axis = np.cross(up, _Z)
    s, c = float(np.linalg.norm(axis)), float(up @ _Z)
    T = np.eye(4)
    if s < 1e-12:
        if c < 0:  # upside down: half a turn about x
            T[:3, :3] = np.diag([1.0, -1.0, -1.0])
        return T
    k = axis / s
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    T[:3, :3] = np.eye(3) + s * K + (1.0 - c) * (K @ K)
    return T


def _points_world(frame: Frame, stride: int = 8, max_depth_m: float = 4.0) -> np.ndarray:
    d = frame.depth_m[::stride, ::stride]
    v, u = np.nonzero((d > 0.2) & (d < max_depth_m) & np.isfinite(d))
    if len(v) == 0:
        return np.zeros((0, 3))
    z = d[v, u].astype(np.float64)
    K = frame.K
    pc = np.stack([(u * stride - K[0, 2]) / K[0, 0] * z, (v * stride - K[1, 2]) / K[1, 1] * z, z])
    return (frame.T_world_cam[:3, :3] @ pc).T + frame.T_world_cam[:3, 3]


def _largest_plane_near(points: np.ndarray, prior: np.ndarray, iterations: int = 300) -> np.ndarray | None:
    """Normal (oriented along `prior`) of the largest plane whose normal is within PRIOR_CONE_DEG of `prior`."""
    if len(points) < 50:
        return None
    rng = np.random.default_rng(0)
    cos_cone = math.cos(math.radians(PRIOR_CONE_DEG))
    best_count, best_inliers = 0, None
    for _ in range(iterations):
        a, b, c = points[rng.choice(len(points), 3, replace=False)]
        n = _unit(np.cross(b - a, c - a))
        if n is None or abs(float(n @ prior)) < cos_cone:
            continue
        inliers = np.abs((points - a) @ n) < PLANE_TOL_M
        count = int(inliers.sum())
        if count > best_count:
            best_count, best_inliers = count, inliers
    if best_inliers is None or best_count < MIN_PLANE_SHARE * len(points):
        return None
    p = points[best_inliers]
    normal = np.linalg.svd(p - p.mean(axis=0), full_matrices=False)[2][-1]  # least-squares refit of the inliers
    return normal if normal @ prior > 0 else -normal


def estimate_up(frames: list[Frame], T_base_cam: np.ndarray | None = None, base_measured: bool = True
                ) -> UpEstimate | None:
    """The world's up from posed `frames` (see the module docstring), or None when none of them has a pose.
    `base_measured` False: the frames' `T_world_base` was derived from camera poses and a mounting (`--poses` of
    camera poses with a robot file), so it says no more than the camera does."""
    posed = [f for f in frames if f.T_world_cam is not None]
    if not posed:
        return None
    gravity = [f.T_world_cam[:3, :3] @ np.asarray(f.extras["accel_cam"], dtype=np.float64)
               for f in posed if f.extras.get("accel_cam") is not None]
    if gravity and (up := _unit(np.mean([g / np.linalg.norm(g) for g in gravity], axis=0))) is not None:
        return UpEstimate(up, "gravity", len(gravity))
    bases = [f.T_world_base[:3, 2] for f in posed if f.T_world_base is not None and base_measured]
    if bases and (up := _unit(np.mean(bases, axis=0))) is not None:
        return UpEstimate(up, "base", len(bases))
    up_cam = np.array([0.0, -1.0, 0.0])
    if T_base_cam is not None and not np.allclose(T_base_cam, np.eye(4)):
        up_cam = np.asarray(T_base_cam, dtype=np.float64)[:3, :3].T @ _Z  # the base's z in the camera frame
    prior = _unit(np.mean([f.T_world_cam[:3, :3] @ up_cam for f in posed], axis=0))
    if prior is None:
        return None
    step = max(1, len(posed) // 5)
    points = np.concatenate([_points_world(f) for f in posed[::step][:5]])
    normal = _largest_plane_near(points, prior)
    if normal is None:
        return UpEstimate(prior, "camera", len(posed))
    return UpEstimate(normal, "plane", len(posed))


class WorldUpAlign(FrameSource):
    """A `FrameSource` whose world is z-up: reads `window` frames ahead at open, estimates the up and, per `mode`,
    rotates every `T_world_cam` / `T_world_base` by `T_aligned_world` or refuses (see the module docstring)."""

    def __init__(self, source: FrameSource, mode: str = "auto", window: int = WINDOW_FRAMES,
                 tolerance_deg: float = TOLERANCE_DEG) -> None:
        if mode not in MODES:
            raise PoseError(f"--world-up must be one of {', '.join(MODES)}, got {mode!r}")
        self.source = source
        self.name = source.name
        self.decodes_in_read = source.decodes_in_read
        self.calibration = getattr(source, "calibration", None)
        self.mode = mode
        self.T_aligned_world = np.eye(4)
        self.estimate: UpEstimate | None = None
        self._ahead: deque[Frame | BaseException] = deque()
        if mode == "z":
            return
        frames = self._read_ahead(window)
        derived = getattr(source, "frame_kind", None) == "camera"  # a PoseFileJoin of camera poses
        T_base_cam = getattr(source, "T_base_cam", None) if derived else None
        if T_base_cam is None:
            T_base_cam = getattr(self.calibration, "T_base_cam", None)
        self.estimate = estimate_up(frames, None if T_base_cam is None else np.asarray(T_base_cam),
                                    base_measured=not derived)
        if self.estimate is None or self.estimate.tilt_deg <= tolerance_deg:
            if self.estimate is not None:
                log.info("%s: the world is z-up (up %.1f deg from +z, by %s over %d frames)", self.name,
                         self.estimate.tilt_deg, self.estimate.method, self.estimate.frames)
            return
        e = self.estimate
        said = (f"{self.name}: the world's up is {e.tilt_deg:.1f} deg from +z (estimated by {e.method} over the "
                f"first {e.frames} frames; more than {tolerance_deg:g} deg)")
        if mode == "refuse":
            raise PoseError(f"{said}; the floor, wall, ceiling and zone tests need a z-up world: pass --world-up "
                            "auto to rotate the poses so the estimated up is +z, or --world-up z if the world is "
                            "z-up (e.g. robot odometry)")
        self.T_aligned_world = rotation_to_z(e.up_world)
        log.warning("%s; every pose is rotated by %.1f deg to make it +z (--world-up z keeps the poses as they are)",
                    said, e.tilt_deg)

    def _read_ahead(self, window: int) -> list[Frame]:
        frames = []
        while len(self._ahead) < window:
            try:
                frame = self.source.read(2.0)
            except EndOfStream as exc:
                self._ahead.append(exc)
                break
            except FrameError as exc:  # a bad frame is handed on in its place, as the reader would have
                self._ahead.append(exc)
                continue
            self._ahead.append(frame)
            frames.append(frame)
        return frames

    @property
    def aligned(self) -> bool:
        return not np.array_equal(self.T_aligned_world, np.eye(4))

    def summary(self) -> dict:
        """What the run folder records: the mode, the estimate and the rotation applied (identity when none)."""
        return {"mode": self.mode, "estimate": None if self.estimate is None else self.estimate.as_dict(),
                "aligned": self.aligned, "T_aligned_world": self.T_aligned_world.tolist()}

    def read(self, timeout_s: float = 1.0) -> Frame:
        if self._ahead:
            item = self._ahead.popleft()
            if isinstance(item, BaseException):
                if isinstance(item, EndOfStream):
                    self._ahead.appendleft(item)  # the end stays the end
                raise item
            frame = item
        else:
            frame = self.source.read(timeout_s)
        if self.aligned:
            if frame.T_world_cam is not None:
                frame.T_world_cam = self.T_aligned_world @ frame.T_world_cam
            if frame.T_world_base is not None:
                frame.T_world_base = self.T_aligned_world @ frame.T_world_base
            frame.extras.pop("pose_tq", None)  # the recording's quaternions no longer describe these poses
        return frame

    def close(self) -> None:
        self.source.close()
