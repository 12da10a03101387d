"""Place a frame with the base's odometry: `T_world_cam = T_world_odom @ T_odom_base @ T_base_cam`."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from firmware_bridge.errors import BridgeError
from runtime.frames.frame import Frame
from runtime.geometry.transforms import T_from_xy_yaw


def odometry_pose_join(base: Any, T_base_cam: np.ndarray, T_world_odom: np.ndarray | None = None,
                       wait_s: float = 1.0) -> Callable[[Frame], Frame]:
    """Pose join for stop-and-go: the base is at rest when a frame is read, so its latest odometry is the frame's
    pose. `T_world_odom` places the odometry origin in the world (identity on a robot). Waits up to `wait_s` for
    the first odometry message after start-up."""
    T_world_odom = np.eye(4) if T_world_odom is None else T_world_odom

    def join(frame: Frame) -> Frame:
        deadline = time.monotonic() + wait_s
        while True:
            try:
                x, y, yaw, _ = base.pose()
                break
            except BridgeError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.02)
        T_world_base = T_world_odom @ T_from_xy_yaw(x, y, yaw)
        frame.T_world_cam = T_world_base @ T_base_cam
        frame.T_world_base = T_world_base
        return frame

    return join
