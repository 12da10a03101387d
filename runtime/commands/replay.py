"""`dynam3d replay`: play a recording through the frame pipeline, printing stamp, shapes and valid depth per frame."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from runtime.commands.arg_types import fraction, positive_int
from runtime.errors import EndOfStream, FrameError, FrameTimeout, RecordingError

HELP = "play a recording back through the frame pipeline and print each frame"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from runtime.commands.bag_args import add_bag_args
    from runtime.commands.pose_args import add_pose_arguments, add_robot_argument

    add_pose_arguments(parser)
    add_robot_argument(parser, "its T_base_cam places the camera for --poses-frame base and on odometry-only bags")
    add_bag_args(parser)
    parser.add_argument("source", type=Path,
                        help="an .mcap, a ROS 2 bag (folder, .mcap, .db3), a RealSense .bag/.db3, or a TUM folder")
    parser.add_argument("--max-frames", type=positive_int, default=None, help="stop after N frames")
    parser.add_argument("--min-valid-depth", type=fraction, default=0.01,
                        help="a frame with less valid depth than this share is reported as bad (0 disables)")


def main(args: argparse.Namespace) -> int:
    from runtime.commands.bag_args import bag_options
    from runtime.commands.pose_args import pose_options, robot_T_base_cam, world_up_mode
    from runtime.sources.open import open_recording

    bad = 0
    n = 0
    T_base_cam = robot_T_base_cam(args)
    with open_recording(args.source, min_valid_depth=args.min_valid_depth, poses=pose_options(args, T_base_cam),
                        world_up=world_up_mode(args), bag=bag_options(args, T_base_cam)) as source:
        while args.max_frames is None or n < args.max_frames:
            try:
                f = source.read(2.0)
            except EndOfStream:
                break
            except FrameTimeout as exc:
                print(f"timeout: {exc}", file=sys.stderr)
                bad += 1
                continue
            except FrameError as exc:  # a bad frame is reported and skipped; the replay goes on
                print(f"bad frame: {exc}", file=sys.stderr)
                bad += 1
                n += 1
                continue
            pose = "pose" if f.T_world_cam is not None else "no-pose"
            mask = " mask" if f.instance_mask is not None else ""
            print(
                f"{f.index:5d} t={f.stamp_s:.6f} rgb={f.width}x{f.height} depth={f.depth_m.shape[1]}x"
                f"{f.depth_m.shape[0]} valid_depth={f.valid_depth_fraction:.3f} fx={f.K[0, 0]:.2f} {pose}{mask}"
            )
            n += 1
    if n == 0:
        raise RecordingError(f"{args.source}: gave no frames; nothing to replay (record one with `dynam3d record`)")
    print(f"{n} frames from {args.source}, {bad} bad")
    return 1 if bad else 0
