"""Live view with rerun (`--viz`, `--viz connect`): RGB, depth, memory points coloured by instance, the zone cells,
the robot path and each action.

The recording goes to `viz.rrd` in the run folder (open it with `rerun viz.rrd`); with `--viz connect` it is also
streamed to a rerun viewer already listening on the default port (start one with `rerun`). rerun is an optional extra
(`pip install 'dynam3d-edge[viz]'`); without it `--viz` fails at start with that instruction, never in the middle of
an episode.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from runtime.errors import ConfigError
from runtime.frames import Frame
from runtime.memory.topdown import _colour as instance_colours  # the same colours as `dynam3d memory inspect --png`

ZONE_BOX_HALF_HEIGHT_M = 0.01  # zones are 2-D cells: drawn as flat squares on the floor


@dataclass
class MemoryView:
    """What the viewer draws of a memory: live points with their instance colours, and the live zones' cells."""

    points: np.ndarray  # [N,3] float32, world frame (as `Memory.points_world`)
    colours_rgb: np.ndarray  # [N,3] uint8, one colour per instance, grey for points in no instance
    instance_ids: np.ndarray  # [N] int, -1 for no instance
    zone_centres: np.ndarray  # [Z,3] float32, cell centres on the floor (z = 0)
    zone_half_sizes: np.ndarray  # [Z,3] float32


def memory_view(memory: Any) -> MemoryView:
    """The points (world frame), their instance ids and colours, and a square per live zone of `memory`."""
    points = np.asarray(memory.points_world(), dtype=np.float32)
    store = memory.store
    live = np.flatnonzero(store.alive[: store.high_water])  # the rows `points_world` returns, in its order
    ids = np.asarray(store.instance[live], dtype=np.int64)
    zone_rows = memory.zones.live_rows()
    centres = np.asarray(memory.zones.positions[zone_rows], dtype=np.float32).reshape(-1, 3).copy()
    centres[:, 2] = 0.0
    half = np.tile(np.float32([memory.config.zone_size_m / 2, memory.config.zone_size_m / 2,
                               ZONE_BOX_HALF_HEIGHT_M]), (len(centres), 1))
    return MemoryView(points, instance_colours(ids)[:, ::-1].copy(), ids, centres, half)


class RerunViz:
    """Logs one entity tree per step on the `step` timeline."""

    def __init__(self, rrd_path: Path, connect: bool = False) -> None:
        try:
            import rerun as rr
        except ModuleNotFoundError:
            raise ConfigError("--viz needs rerun: pip install 'dynam3d-edge[viz]' (rerun-sdk)") from None
        self.rr = rr
        rr.init("dynam3d", spawn=False)
        rr.save(str(rrd_path))
        if connect:
            rr.connect_grpc()
        self.path_xyz: list[np.ndarray] = []
        self.rrd_path = Path(rrd_path)

    def log_step(self, index: int, frame: Frame, memory: Any, action_text: str) -> None:
        """RGB, depth, camera pose, memory points by instance and zone cells, path so far, and the decided action."""
        rr = self.rr
        rr.set_time("step", sequence=index)
        rr.log("camera/rgb", rr.Image(frame.rgb))
        rr.log("camera/depth", rr.DepthImage(frame.depth_m, meter=1.0))
        if frame.T_world_cam is not None:
            T = frame.T_world_cam
            rr.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            self.path_xyz.append(T[:3, 3].copy())
            rr.log("world/path", rr.LineStrips3D([np.asarray(self.path_xyz)]))
        if hasattr(memory, "points_world") and hasattr(memory, "store"):
            view = memory_view(memory)
            if len(view.points):
                rr.log("world/memory/points", rr.Points3D(view.points, colors=view.colours_rgb, radii=0.02))
            rr.log("world/memory/zones", rr.Boxes3D(centers=view.zone_centres, half_sizes=view.zone_half_sizes,
                                                    colors=[(0, 120, 200)]))
        rr.log("action", rr.TextLog(action_text))

    def close(self) -> None:
        self.rr.disconnect()
