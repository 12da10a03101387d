"""The per-frame geometry the memory update needs, made ahead of the step on a reader thread.

The cells' back-projection (`cell_geometry`), the memory pose and the depth summary depend only on the frame and the
memory's fixed profile and config, not on what the memory holds. `prepare_frame_geometry` makes them where the CLIP
input is made (`ReadAhead`, `BackgroundReader`, at idle CPU priority) and attaches them to `frame.prepared`;
`prepared_frame_geometry` hands them to `Memory.update` only when they were made from this frame's very depth array,
intrinsics, pose and grid, so the update is the same whether or not a reader thread ran first.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from runtime.compat import CompatProfile
from runtime.frames.frame import Frame
from runtime.memory.grid import CellGeometry, GridTransform, cell_geometry, memory_pose

KEY = "memory_geometry"


@dataclass(frozen=True)
class FrameGeometry:
    """What one frame's update reads besides its features and segments, with what it was made from."""

    depth_m: np.ndarray  # the frame's depth array (a reference: identity says the geometry is still current)
    K: np.ndarray  # copies of the inputs, compared before use
    T_mem_cam: np.ndarray
    grid: GridTransform
    profile: CompatProfile
    floor_z_m: float
    cells: CellGeometry


@lru_cache(maxsize=16)
def grid_for(height: int, width: int, n: int, model_size: int = 336) -> GridTransform:
    """One `GridTransform` per frame size (and crop): its cell bounds and centres are computed once, not on every
    update."""
    return GridTransform(height, width, n, model_size)


def make_frame_geometry(frame: Frame, profile: CompatProfile, floor_z_m: float, grid: GridTransform
                        ) -> FrameGeometry:
    """Back-project `frame`'s cells with its pose into the memory frame (raises `PoseError` without a pose)."""
    T = memory_pose(frame, profile, floor_z_m)
    cells = cell_geometry(frame, T, profile, grid)
    cells.patch_pos_features()  # computed now and kept: the policy reads it for this frame
    return FrameGeometry(frame.depth_m, frame.K.copy(), T, grid, profile, float(floor_z_m), cells)


def prepare_frame_geometry(frame: Frame, profile: CompatProfile, floor_z_m: float, n: int) -> Frame:
    """Attach the frame's memory geometry to `frame.prepared` (for reader threads); frames without a pose yet (the
    loop joins it later) get only their depth summary. Returns the same frame."""
    frame.depth_stats()
    if frame.T_world_cam is not None:
        frame.prepared[KEY] = make_frame_geometry(frame, profile, floor_z_m, grid_for(frame.height, frame.width, n))
    return frame


def prepared_frame_geometry(frame: Frame, T_mem_cam: np.ndarray, profile: CompatProfile, floor_z_m: float,
                            grid: GridTransform) -> CellGeometry | None:
    """The cell geometry attached to `frame` if it was made from its current depth, K, pose and this grid."""
    made = frame.prepared.get(KEY)
    if not isinstance(made, FrameGeometry) or made.depth_m is not frame.depth_m:
        return None
    if made.profile != profile or made.floor_z_m != float(floor_z_m) or made.grid != grid:
        return None
    if not (np.array_equal(made.K, frame.K) and np.array_equal(made.T_mem_cam, T_mem_cam)):
        return None
    return made.cells
