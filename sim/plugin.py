"""The sim as a `dynam3d.sources` plugin: scripted scenarios for `record`, a closed loop with a simulated base.

Registered by the entry point in pyproject.toml, so the runtime opens `--source sim` without importing this package by
name. pybullet is imported only when a source is opened.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from typing import Any

from runtime.errors import ConfigError
from runtime.sources.registry import ClosedLoop, SourceOptions
from runtime.sources.source import FrameSource

log = logging.getLogger(__name__)


def _needs_pybullet(exc: ModuleNotFoundError) -> ConfigError:
    return ConfigError(f"--source sim needs the [sim] extra (pip install '.[sim]'): {exc}")


class MonitorView(FrameSource):
    """The collision monitor's camera in the sim: the world rendered small (`SimWorld.render_small`) at the base's
    true pose, stamped with `time.monotonic`. The loop's decision frames keep the full size. With `wide_depth`, the
    depth stream before alignment too (`extras["depth_unaligned"]`, `SimWorld.render_depth_stream`), at this size."""

    def __init__(self, world: Any, pose_fn: Any, origin: tuple[float, float, float], width: int = 160,
                 height: int = 120, wide_depth: bool = False) -> None:
        self.world, self.pose_fn, self.origin, self.width, self.height = world, pose_fn, origin, width, height
        self.wide_depth = wide_depth
        self.index = 0

    def read(self, timeout_s: float = 1.0) -> Any:
        import math

        import numpy as np

        from runtime.frames import Frame
        from runtime.geometry.transforms import T_from_xy_yaw
        from runtime.safety.gate import UNALIGNED_DEPTH

        stamp = time.monotonic()
        x, y, yaw = self.pose_fn()
        ox, oy, oyaw = self.origin
        c, s = math.cos(oyaw), math.sin(oyaw)
        T_world_base = T_from_xy_yaw(ox + c * x - s * y, oy + s * x + c * y, oyaw + yaw)
        T_world_cam = T_world_base @ self.world.T_base_cam
        rgb, depth, mask, K = self.world.render_small(T_world_cam, self.width, self.height)
        extras = {}
        if self.wide_depth:
            extras[UNALIGNED_DEPTH] = self.world.render_depth_stream(T_world_cam, self.width, self.height)
        self.index += 1
        return Frame(rgb=rgb, depth_m=depth, K=K, stamp_s=stamp, depth_scale_m=self.world.depth_scale_m,
                     T_world_cam=T_world_cam, T_world_base=np.asarray(T_world_base), index=self.index,
                     source="sim:monitor", instance_mask=mask, extras=extras)


class SimSourcePlugin:
    """`--source sim`: the pybullet world rendered from a scenario's poses or from a simulated AgileX base."""

    name = "sim"

    def open_frames(self, options: SourceOptions) -> FrameSource:
        try:
            from sim.source import SimFrameSource
        except ModuleNotFoundError as exc:
            raise _needs_pybullet(exc) from exc
        return SimFrameSource(scenario=options.scenario, seed=options.seed, width=options.width,
                              height=options.height, num_frames=options.num_frames)

    def open_closed_loop(self, options: SourceOptions, limits: Any, dry_run: bool,
                         stack: contextlib.ExitStack) -> ClosedLoop:
        """Sim world + AgilexSimFirmware on a virtual CAN bus + the real AgileX backend over it. The firmware moves
        like a real base, not like the robot file (`sim.base_model`: track, slip, noise, jitter drawn from the seed),
        so the odometry that places the gate's map drifts from the world as it would on the robot. With a base
        (not a dry run) the frames carry the depth stream before alignment, as a RealSense's do."""
        try:
            from sim.base_model import BaseImperfection
            from sim.contacts import ContactWatch
            from sim.source import SimFrameSource
            from sim.world import SimWorld
        except ModuleNotFoundError as exc:
            raise _needs_pybullet(exc) from exc
        from firmware_bridge.factory import open_base
        from runtime.geometry.transforms import T_from_xy_yaw
        from runtime.poses.odometry_join import odometry_pose_join

        world = stack.enter_context(SimWorld(seed=options.seed, width=options.width, height=options.height))
        host_track_m = getattr(limits, "track_m", 0.5)
        imperfect = BaseImperfection.for_seed(options.seed, host_track_m)  # odometry drifts from the truth
        log.info("sim base (seed %d): %s", options.seed, imperfect.describe(host_track_m))
        firmware = imperfect.firmware(f"dynam3d-sim-{os.getpid()}", seed=options.seed).start()
        stack.callback(firmware.stop)
        b = options.body
        if b is not None:
            world.set_body(b.length_m, b.width_m, b.height_m, b.origin_x_m, b.origin_y_m)
        base = None
        if not dry_run:
            base = stack.enter_context(open_base("agilex", channel=firmware.host_channel, interface="virtual",
                                                 limits=limits))
        origin = world.start_pose
        wide = base is not None  # the depth stream's full width for the gate and the monitor: a second render
        source = SimFrameSource.from_pose_provider(world, firmware.true_pose, origin_pose=origin,
                                                   clock_fn=time.monotonic, wide_depth=wide)
        stack.callback(source.close)
        contacts = None
        if b is not None:
            watch = ContactWatch(world, firmware.true_pose, origin).start()
            stack.callback(watch.stop)
            contacts = watch.snapshot
        pose_of = None
        if base is not None:
            pose_of = odometry_pose_join(base, world.T_base_cam, T_from_xy_yaw(*origin))
        monitor_source = MonitorView(world, firmware.true_pose, origin, wide_depth=wide)
        lidar_port = None
        if options.lidar is not None and options.lidar.enabled:  # [lidar] in the robot file: ray casts on a pty
            from sim.lidar import start_sim_lidar

            sim_lidar = start_sim_lidar(world, firmware.true_pose, origin, options.lidar, b, seed=options.seed)
            stack.callback(sim_lidar.stop)
            lidar_port = sim_lidar.port
        return ClosedLoop(source, base, pose_of, world.T_base_cam, contacts, monitor_source, lidar_port)


plugin = SimSourcePlugin()
