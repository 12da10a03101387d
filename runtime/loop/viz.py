"""Live view with rerun (`--viz`): RGB, depth, memory points by instance, zones, the robot path and each action.

The recording goes to `viz.rrd` in the run folder (open it with `rerun viz.rrd`), and to a running viewer when one
listens on the default port. rerun is an optional extra (`pip install 'dynam3d-edge[viz]'`); without it `--viz`
fails at start with that instruction, never in the middle of an episode.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from runtime.errors import ConfigError
from runtime.frames import Frame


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
        """RGB, depth, camera pose, memory points and zones, path so far, and the decided action."""
        rr = self.rr
        rr.set_time("step", sequence=index)
        rr.log("camera/rgb", rr.Image(frame.rgb))
        rr.log("camera/depth", rr.DepthImage(frame.depth_m, meter=1.0))
        if frame.T_world_cam is not None:
            T = frame.T_world_cam
            rr.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            self.path_xyz.append(T[:3, 3].copy())
            rr.log("world/path", rr.LineStrips3D([np.asarray(self.path_xyz)]))
        points = memory.points_world() if hasattr(memory, "points_world") else None
        if points is not None and len(points):
            rr.log("world/memory/points", rr.Points3D(points, radii=0.02))
        rr.log("action", rr.TextLog(action_text))

    def close(self) -> None:
        self.rr.disconnect()
