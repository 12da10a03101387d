"""`SimFrameSource`: the sim as a `FrameSource`, driven by a scripted scenario or by an external base pose.

Frames carry `T_world_cam`, the ground-truth `instance_mask`, `depth_scale_m = 0.001` (depth is quantised to 1 mm),
a sim-time `stamp_s`, `T_world_base`, and `extras` with `T_base_cam`, `base_pose` (world), `odom_pose` (what a
pose provider returned, when it has an origin) and the world edits applied just before the frame (`edits`).
With `wide_depth`, also `depth_unaligned`: the D435's depth stream before its alignment to colour (79 degrees wide
against the colour's 55), as the RealSense sources give it, for the safety layers; a second render per frame, so
only where they run (the closed loop with a base, `bench/safety.py`).
A scenario ends with `EndOfStream`; a pose-driven source runs until `num_frames` (or forever).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

import numpy as np

from runtime.errors import ConfigError, EndOfStream
from runtime.frames import Frame
from runtime.safety.gate import UNALIGNED_DEPTH
from runtime.sources import FrameSource
from sim.scenarios import Scenario, build_scenario
from sim.world import SimWorld

log = logging.getLogger(__name__)

PoseFn = Callable[[], tuple[float, float, float]]


class SimFrameSource(FrameSource):
    """Frames rendered by a `SimWorld`.

    `SimFrameSource("dynamic", seed=0, width=320, height=240)` plays a scenario (poses and edits, stamps at the
    scenario's step rate); `SimFrameSource.from_pose_provider(world, pose_fn)` renders wherever `pose_fn()` says the
    base is (a simulated base firmware), stamped by `clock_fn()` or at `fps`.
    """

    def __init__(
        self,
        scenario: str = "static",
        seed: int = 0,
        width: int = 640,
        height: int = 480,
        num_frames: int | None = None,
        *,
        world: SimWorld | None = None,
        wide_depth: bool = False,
    ) -> None:
        self._owns_world = world is None
        self.world = SimWorld(seed=seed, width=width, height=height) if world is None else world
        self.scenario: Scenario | None = build_scenario(scenario, self.world, num_frames)
        self.name = f"sim:{scenario}"
        self.fps = self.scenario.rate_hz
        self.num_frames: int | None = len(self.scenario)
        self._pose_fn: PoseFn | None = None
        self._clock_fn: Callable[[], float] | None = None
        self._origin: tuple[float, ...] | None = None
        self._index = 0
        self._closed = False
        self.wide_depth = wide_depth

    @classmethod
    def from_pose_provider(
        cls,
        world: SimWorld,
        pose_fn: PoseFn,
        *,
        fps: float = 30.0,
        clock_fn: Callable[[], float] | None = None,
        num_frames: int | None = None,
        origin_pose: tuple[float, float, float] | None = None,
        wide_depth: bool = False,
    ) -> SimFrameSource:
        """A source that renders `world` at `pose_fn()` -> (x_m, y_m, yaw_rad) on every read.

        `origin_pose` is where the pose_fn frame's origin lies in the world (a simulated firmware starts its odometry
        at (0, 0, 0); pass `world.start_pose` to start it in room A); None means pose_fn gives world poses.
        Stamps come from `clock_fn()` (sim time of the base) when given, else index / `fps`. The world is not closed
        by this source (its owner shares it with the base simulation).
        """
        if not fps > 0:
            raise ConfigError(f"sim source fps must be > 0, got {fps}")
        if num_frames is not None and num_frames < 1:
            raise ConfigError(f"sim source num_frames must be >= 1 or None (endless), got {num_frames}")
        self = cls.__new__(cls)
        self._owns_world = False
        self.world = world
        self.scenario = None
        self.name = "sim:pose"
        self.fps = float(fps)
        self.num_frames = num_frames
        self._pose_fn = pose_fn
        self._clock_fn = clock_fn
        self._origin = None if origin_pose is None else tuple(float(v) for v in origin_pose)
        self._index = 0
        self._closed = False
        self.wide_depth = wide_depth
        return self

    # -- facts a recorder needs ------------------------------------------------------------------------------------
    @property
    def K(self) -> np.ndarray:
        return self.world.K.copy()

    @property
    def T_base_cam(self) -> np.ndarray:
        return self.world.T_base_cam.copy()

    @property
    def depth_scale_m(self) -> float:
        return self.world.depth_scale_m

    @property
    def width(self) -> int:
        return self.world.width

    @property
    def height(self) -> int:
        return self.world.height

    def __len__(self) -> int:
        if self.num_frames is None:
            raise TypeError("an endless pose-driven sim source has no length")
        return self.num_frames

    # -- FrameSource ------------------------------------------------------------------------------------------------
    def read(self, timeout_s: float = 1.0) -> Frame:
        """Apply the edits due at this step, move the base, render and return the frame; `EndOfStream` at the end.

        Rendering is synchronous, so `timeout_s` never expires here.
        """
        if self._closed:
            raise EndOfStream(f"{self.name}: source is closed")
        if self.num_frames is not None and self._index >= self.num_frames:
            raise EndOfStream(f"{self.name}: all {self.num_frames} frames read")
        step = self._index
        edits = []
        odom_pose = None
        if self.scenario is not None:
            for edit in self.scenario.edits_at(step):
                edit.apply(self.world)
                edits.append(edit.as_dict())
                log.info("%s step %d: %s object %d", self.name, step, edit.action, edit.object_id)
            pose = self.scenario.poses[step]
            stamp_s = step / self.fps
        else:
            assert self._pose_fn is not None
            pose = tuple(float(v) for v in self._pose_fn())
            if len(pose) != 3 or not np.all(np.isfinite(pose)):
                raise ConfigError(f"{self.name}: pose_fn must return finite (x_m, y_m, yaw_rad), got {pose}")
            if self._origin is not None:
                odom_pose = pose
                ox, oy, oyaw = self._origin
                c, s = math.cos(oyaw), math.sin(oyaw)
                pose = (ox + c * pose[0] - s * pose[1], oy + s * pose[0] + c * pose[1], oyaw + pose[2])
            stamp_s = float(self._clock_fn()) if self._clock_fn is not None else step / self.fps
        self.world.set_base_pose(*pose)
        T_world_base = self.world.T_world_base
        T_world_cam = self.world.T_world_cam
        rgb, depth_m, mask = self.world.render(T_world_cam)
        wide = {}
        if self.wide_depth:
            wide[UNALIGNED_DEPTH] = self.world.render_depth_stream(T_world_cam, self.world.width, self.world.height)
        self._index += 1
        return Frame(
            rgb=rgb,
            depth_m=depth_m,
            K=self.world.K.copy(),
            stamp_s=stamp_s,
            depth_scale_m=self.world.depth_scale_m,
            T_world_cam=T_world_cam,
            T_world_base=T_world_base,
            index=step,
            source=self.name,
            instance_mask=mask,
            extras={
                "T_base_cam": self.world.T_base_cam.copy(),
                "base_pose": pose,
                "edits": edits,
                "odom_pose": odom_pose,
                **wide,
            },
        )

    def close(self) -> None:
        """Stop the source; closes the world only when this source created it. Safe to call twice."""
        if not self._closed:
            self._closed = True
            if self._owns_world:
                self.world.close()
