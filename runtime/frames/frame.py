"""`Frame`: one posed RGB-D image, the unit every stage of a step reads (architecture.md, "One step, as data")."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from runtime.errors import FrameError

DEPTH_STATS_KEY = "depth_stats"


@dataclass(frozen=True)
class DepthStats:
    """Summary of one depth image: the share of valid (> 0) pixels and the largest depth (0 when none)."""

    depth_m: np.ndarray  # the array they were computed from (a reference, to check they are still current)
    valid_fraction: float
    max_m: float


@dataclass
class Frame:
    """RGB-D frame with depth aligned to colour, its colour intrinsics, pose and stamp.

    `depth_m` is metric z-depth (0 = invalid, never NaN after construction); `depth_scale_m` is the metres per raw unit
    of the source (0.001 for a D435, 1/5000 for TUM), kept so a recording can be written back losslessly.
    `T_world_cam` is None until the pose join has run; `T_world_base` is the base pose it was joined with (None when
    the source knows only the camera pose). `instance_mask` holds ground-truth instance ids where a
    simulator or fixture provides them (0 = background). `prepared` holds model inputs a reader thread computed
    ahead of the step; it is never recorded.
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    K: np.ndarray
    stamp_s: float
    depth_scale_m: float
    T_world_cam: np.ndarray | None = None
    T_world_base: np.ndarray | None = None
    index: int = 0
    source: str = ""
    instance_mask: np.ndarray | None = None
    extras: dict = field(default_factory=dict)
    # model inputs computed from this frame ahead of its step by a reader thread (`Perception.prepare`), keyed by
    # what made them; a consumer checks they were made from this frame's `rgb` before using them
    prepared: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        where = self.source or "frame"
        if self.rgb.ndim != 3 or self.rgb.shape[2] != 3 or self.rgb.dtype != np.uint8:
            raise FrameError(f"{where}: rgb must be uint8 HxWx3, got {self.rgb.dtype} {self.rgb.shape}")
        if self.depth_m.shape != self.rgb.shape[:2]:
            raise FrameError(
                f"{where}: depth {self.depth_m.shape} does not match colour {self.rgb.shape[:2]}; "
                "depth must be aligned to colour (same resolution)"
            )
        depth = np.asarray(self.depth_m, dtype=np.float32)
        bad = ~np.isfinite(depth) | (depth < 0)
        if bad.any():
            depth = np.where(bad, np.float32(0.0), depth)
        self.depth_m = depth
        self.K = np.asarray(self.K, dtype=np.float64)
        if self.K.shape != (3, 3):
            raise FrameError(f"{where}: K must be 3x3, got {self.K.shape}")
        if not self.depth_scale_m > 0:
            raise FrameError(f"{where}: depth_scale_m must be > 0, got {self.depth_scale_m}")
        if self.T_world_cam is not None:
            self.T_world_cam = np.asarray(self.T_world_cam, dtype=np.float64)
            if self.T_world_cam.shape != (4, 4):
                raise FrameError(f"{where}: T_world_cam must be 4x4, got {self.T_world_cam.shape}")
        if self.T_world_base is not None:
            self.T_world_base = np.asarray(self.T_world_base, dtype=np.float64)
            if self.T_world_base.shape != (4, 4):
                raise FrameError(f"{where}: T_world_base must be 4x4, got {self.T_world_base.shape}")

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])

    @property
    def valid_depth_fraction(self) -> float:
        """Share of pixels with usable depth (> 0)."""
        return self.depth_stats().valid_fraction

    def depth_stats(self) -> DepthStats:
        """Valid share and farthest depth of `depth_m`, computed once per depth array and kept in `prepared`.

        Readers that check the valid share, and reader threads that prepare frames, compute them off the loop's
        thread; the loop's `require_depth` and the memory's cull bound then only look them up. A new `depth_m`
        array (not one written in place) makes them be computed again."""
        made = self.prepared.get(DEPTH_STATS_KEY)
        if isinstance(made, DepthStats) and made.depth_m is self.depth_m:
            return made
        depth = self.depth_m
        made = DepthStats(depth, float(np.count_nonzero(depth > 0)) / depth.size,
                          float(depth.max()) if depth.size else 0.0)
        self.prepared[DEPTH_STATS_KEY] = made
        return made

    def require_depth(self, min_fraction: float = 0.01) -> None:
        """Raise `FrameError` when too little of the depth is valid for the memory to use (all-zero or NaN frames)."""
        frac = self.valid_depth_fraction
        if frac < min_fraction:
            raise FrameError(
                f"{self.source or 'frame'} #{self.index}: only {frac:.1%} of depth pixels are valid "
                f"(need {min_fraction:.0%}); check the depth stream, the emitter and the minimum range"
            )
