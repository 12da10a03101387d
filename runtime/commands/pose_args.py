"""`--poses FILE`, `--poses-frame`, `--world-up` for commands that read recordings (run, profile, replay, explore)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from runtime.poses.pose_file import PoseFileOptions


def add_pose_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--poses", type=Path, default=None,
                        help="place the recording's frames with this pose file: a TUM trajectory (t tx ty tz qx qy "
                             "qz qw) or an odometry .mcap; needed for a RealSense .bag, which has no poses")
    parser.add_argument("--poses-frame", choices=("camera", "base"), default="camera",
                        help="what a TUM pose file places: camera (T_world_cam, TUM groundtruth; default) or base "
                             "(T_world_base, odometry; the camera is placed with the robot file's T_base_cam)")
    add_world_up_argument(parser)


def add_world_up_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--world-up", choices=("auto", "z", "refuse"), default="auto",
                        help="is the recording's world z-up? auto (default): estimate from the first frames (gravity, "
                             "base poses, or the floor/table plane) and, if more than 10 deg off, rotate every pose so "
                             "it is (logged, and kept in the run's summary); z: trust the poses as they are (robot "
                             "odometry is z-up); refuse: stop with an error when it is not")


def world_up_mode(args: argparse.Namespace) -> str:
    """`--world-up` of `args` (z where a command has no such flag)."""
    return getattr(args, "world_up", "z")


def add_robot_argument(parser: argparse.ArgumentParser, purpose: str) -> None:
    """`--robot` of the commands that read recordings (replay, explore, record): the same name as on `run`."""
    parser.add_argument("--robot", default=None,
                        help=f"robot TOML, or a shipped name (sim, scout_mini_d435i, kobuki): {purpose}. Default: "
                             "none (the recording's own T_base_cam)")


def robot_T_base_cam(args: argparse.Namespace) -> np.ndarray | None:
    """`T_base_cam` of `--robot`, or None without it."""
    if getattr(args, "robot", None) is None:
        return None
    from runtime.config.robot import load_robot_config

    return load_robot_config(args.robot).extrinsic.T_base_cam()


def pose_options(args: argparse.Namespace, T_base_cam: np.ndarray | None = None) -> PoseFileOptions | None:
    """The pose-file options of `args`, or None without `--poses`."""
    path = getattr(args, "poses", None)
    if path is None:
        return None
    return PoseFileOptions(Path(path), getattr(args, "poses_frame", "camera"), T_base_cam)
