"""Ground-truth segments for the memory (`explore --masks gt`, `memory eval`): the frame's instance mask per cell.

Each of the 24x24 cells takes the GT id of the pixel under its centre in the full image (the pixel the cell's depth
and position come from), so memory errors can be told apart from segmentation errors. Background (id 0: floor,
walls, ceiling) is one segment, as a segmenter that does not separate structure would give it.
"""

from __future__ import annotations

import numpy as np

from runtime.errors import FrameError
from runtime.frames.frame import Frame
from runtime.geometry.crop import CropGeometry


def gt_segments(frame: Frame, grid: int = 24) -> np.ndarray:
    """[grid, grid] int64 GT ids of the frame's cells; FrameError when the frame carries no instance mask."""
    if frame.instance_mask is None:
        raise FrameError(
            f"frame {frame.index} from {frame.source} has no instance mask; --masks gt needs a recording with "
            "ground-truth masks (a TUM folder with mask.txt, or an MCAP with /camera/instance_mask)"
        )
    geometry = CropGeometry.for_image(frame.width, frame.height, grid=grid)
    u, v = geometry.cell_pixels_full()
    return np.asarray(frame.instance_mask)[v, u].astype(np.int64)
