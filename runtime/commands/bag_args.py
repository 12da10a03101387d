"""`--rgb-topic`, `--depth-topic`, `--info-topic`, `--odom-topic`, `--camera-frame`, `--base-frame`: what a ROS 2
bag's topics and frames are, for every command that reads a recording (run, profile, replay, explore, record,
export-tum). Unset, each is found from the bag (runtime.sources.bag_topics)."""

from __future__ import annotations

import argparse

import numpy as np

from runtime.commands.arg_types import positive_float
from runtime.sources.bag_topics import DEFAULT_MAX_PAIR_DT_S, BagOptions


def add_bag_args(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("ROS 2 bags", "for a --source that is a ros2 bag (folder, .mcap or .db3)")
    group.add_argument("--rgb-topic", default=None,
                       help="colour Image or CompressedImage (default: the driver's, e.g. /camera/camera/color/"
                            "image_raw)")
    group.add_argument("--depth-topic", default=None,
                       help="depth Image, 16UC1 mm or 32FC1 m (default: aligned_depth_to_color, else depth/"
                            "image_rect_raw, registered to colour)")
    group.add_argument("--info-topic", default=None, help="colour CameraInfo (default: beside --rgb-topic)")
    group.add_argument("--odom-topic", default=None,
                       help="nav_msgs/Odometry to place the base (default: /tf; /odom when tf does not place the "
                            "camera); the camera is mounted by tf_static or the robot file's T_base_cam")
    group.add_argument("--camera-frame", default=None,
                       help="the camera's optical frame in tf (default: the colour image's frame_id)")
    group.add_argument("--base-frame", default=None, help="the robot's base frame in tf (default: base_link)")
    group.add_argument("--max-pair-dt-s", type=positive_float, default=DEFAULT_MAX_PAIR_DT_S,
                       help="colour and depth stamps closer than this pair into one frame")


def bag_options(args: argparse.Namespace, T_base_cam: np.ndarray | None = None) -> BagOptions:
    """The bag options of `args`; `T_base_cam` (the robot file's) mounts the camera on odometry-only bags."""
    return BagOptions(
        rgb_topic=getattr(args, "rgb_topic", None), depth_topic=getattr(args, "depth_topic", None),
        info_topic=getattr(args, "info_topic", None), odom_topic=getattr(args, "odom_topic", None),
        camera_frame=getattr(args, "camera_frame", None), base_frame=getattr(args, "base_frame", None),
        max_pair_dt_s=getattr(args, "max_pair_dt_s", DEFAULT_MAX_PAIR_DT_S), T_base_cam=T_base_cam)
