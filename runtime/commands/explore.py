"""`dynam3d explore <recording> --save map.d3m`: build a memory from a scan recording (paper Table 3, pre-exploration).

Frames come from `runtime.sources.open_recording` (TUM folder or MCAP), features and segments from the build's
perception stage, the three memory networks from the build's ONNX sessions. The map is saved atomically at the end
(and every `--save-every` frames), so `dynam3d run --memory map.d3m` can start from it.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from tqdm import tqdm

from runtime.commands.arg_types import non_negative_int, positive_int
from runtime.errors import Dynam3DError

HELP = "build a 3D memory from a scan recording and save it (.d3m)"
log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from runtime.commands.bag_args import add_bag_args
    from runtime.commands.pose_args import add_pose_arguments, add_robot_argument

    add_pose_arguments(parser)
    add_robot_argument(parser, "its T_base_cam places the camera for --poses-frame base and on odometry-only bags")
    add_bag_args(parser)
    parser.add_argument("recording", type=Path,
                        help="a TUM RGB-D folder, an MCAP recording with poses or a ROS 2 bag with tf or odometry")
    parser.add_argument("--save", type=Path, required=True, help="where to write the memory (.d3m)")
    parser.add_argument("--force", action="store_true", help="overwrite an existing --save file")
    parser.add_argument("--build", type=Path, default=Path("build/demo"), help="build folder (default %(default)s)")
    parser.add_argument("--compat", default=None,
                        help="must be the build's compat profile (a check; default: the build's)")
    parser.add_argument("--providers", default="cpu",
                        help="onnxruntime providers in order of preference, comma separated: cpu, cuda, tensorrt")
    parser.add_argument("--max-frames", type=positive_int, default=None, help="stop after this many frames")
    parser.add_argument("--stride", type=positive_int, default=1, help="use every N-th frame (default 1)")
    parser.add_argument("--save-every", type=non_negative_int, default=0,
                        help="also save every N frames (0 = only at the end)")
    parser.add_argument("--max-points", type=positive_int, default=None,
                        help="capacity of the map (oldest points evicted)")
    parser.add_argument("--masks", choices=["auto", "gt"], default="auto",
                        help="segments from the build's segmenter (auto) or the recording's ground-truth masks (gt)")


def main(args: argparse.Namespace) -> int:
    from runtime.artifacts.manifest import load_build
    from runtime.artifacts.sessions import SessionFactory
    from runtime.atomic_io import check_file_target
    from runtime.commands.bag_args import bag_options
    from runtime.commands.pose_args import pose_options, robot_T_base_cam, world_up_mode
    from runtime.compat import announce_compat, compat_origin, get_compat
    from runtime.memory import Memory, MemoryConfig
    from runtime.memory.onnx_networks import OnnxMemoryNetworks
    from runtime.perception.gt_masks import gt_segments
    from runtime.perception.stage import Perception
    from runtime.sources import open_recording

    if args.stride < 1:
        raise Dynam3DError(f"--stride must be >= 1, got {args.stride}; give 1 for every frame, 2 for every other")
    check_file_target(args.save, "memory file (.d3m)")  # before the frames are read, not after
    if args.save.exists() and not args.force:
        raise Dynam3DError(f"--save {args.save} exists; pass --force to overwrite it, or give another path")
    build = load_build(args.build)
    profile = get_compat(args.compat or build.compat)
    announce_compat(profile, compat_origin(args.compat, build.weights_source))
    sessions = SessionFactory(build, providers=[p.strip() for p in args.providers.split(",") if p.strip()])
    nets = OnnxMemoryNetworks.from_build(build, sessions)
    mem = Memory(nets, profile, MemoryConfig(feature_dim=build.feature_dim, max_points=args.max_points))
    used = 0
    T_base_cam = robot_T_base_cam(args)
    source = open_recording(args.recording, poses=pose_options(args, T_base_cam), world_up=world_up_mode(args),
                            bag=bag_options(args, T_base_cam))
    with source, Perception(sessions, profile) as perception:
        total = len(source) if hasattr(source, "__len__") else None
        # a live bar on a terminal only (tqdm turns itself off without a TTY, so logs and tests stay plain)
        for i, frame in enumerate(tqdm(source, total=total, desc="explore", unit="frame", disable=None, leave=False)):
            if i % args.stride:
                continue
            if frame.T_world_cam is None:
                log.warning("frame %d has no pose; skipped", frame.index)
                continue
            result = perception(frame)
            segments = gt_segments(frame) if args.masks == "gt" else result.segments
            stats = mem.update(frame, result.patch_features, segments)
            used += 1
            log.info("frame %d: +%d points, -%d culled, %d instances", frame.index, stats.inserted, stats.culled,
                     len(mem.instances))
            if args.save_every and used % args.save_every == 0:
                mem.save(args.save)
            if args.max_frames and used >= args.max_frames:
                break
    if used == 0:
        raise Dynam3DError(f"{args.recording}: no posed frames; nothing to explore: give the recording its poses "
                           f"(--poses FILE, or a TUM folder's groundtruth.txt)")
    mem.save(args.save)
    s = mem.summary()
    print(f"saved {args.save}: {s['frames']} frames, {s['points']} points, {s['instances']} instances, "
          f"{s['zones']} zones")
    return 0
