"""`dynam3d record`: frames (colour, aligned depth, intrinsics, poses, GT masks) from a source into one MCAP file."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np
from tqdm import tqdm

from runtime.commands.arg_types import non_negative_int, positive_float, positive_int
from runtime.commands.bag_args import add_bag_args
from runtime.errors import ConfigError, EndOfStream, FrameTimeout, RecordingError, StorageError

HELP = "record frames and poses from a source into an MCAP file"
log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--source", default="sim", help="sim, realsense, or a recording (.mcap, .bag, .db3, TUM dir)")
    parser.add_argument("--scenario", default="static", choices=["static", "dynamic"], help="sim scenario")
    parser.add_argument("--frames", type=positive_int, default=None,
                        help="number of frames (sim: resample the scenario to N; default: whole scenario/recording; "
                             "realsense: 300)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="sim layout seed")
    parser.add_argument("--width", type=positive_int, default=640, help="colour width in pixels (sim, realsense)")
    parser.add_argument("--height", type=positive_int, default=480, help="colour height in pixels (sim, realsense)")
    parser.add_argument("--out", type=Path, required=True, help="output .mcap file")
    parser.add_argument("--force", action="store_true", help="overwrite --out")
    from runtime.commands.pose_args import add_robot_argument

    add_robot_argument(parser, "its T_base_cam is written into the recording when the source has none of its own "
                               "(a live camera)")
    parser.add_argument("--timeout-s", type=positive_float, default=2.0, help="per-frame read timeout (live cameras)")
    from runtime.commands.pose_args import add_world_up_argument

    add_world_up_argument(parser)  # a recording's poses only; the sim and a live camera are z-up by construction
    add_bag_args(parser)


def main(args: argparse.Namespace) -> int:
    from runtime.commands.bag_args import bag_options
    from runtime.sources.mcap_recording import McapWriter
    from runtime.sources.open import is_recording_spec, open_source
    from runtime.sources.registry import SourceOptions

    if args.frames is not None and args.frames < 1:
        raise ConfigError(f"--frames must be >= 1, got {args.frames}; give how many frames to record")
    if args.out.suffix.lower() != ".mcap":
        raise ConfigError(f"--out {args.out}: the recording format is MCAP; name the file *.mcap")
    plugin = args.source != "realsense" and not is_recording_spec(args.source)
    limit = args.frames if args.frames is not None else (300 if args.source == "realsense" else None)
    if args.source != "realsense" and not plugin:
        from runtime.commands.pose_args import robot_T_base_cam
        from runtime.sources.open import open_recording

        source = open_recording(Path(args.source), world_up=args.world_up,
                                bag=bag_options(args, robot_T_base_cam(args)))
    else:
        source = open_source(args.source, SourceOptions(scenario=args.scenario, seed=args.seed, width=args.width,
                                                        height=args.height, num_frames=args.frames if plugin else None))
    T_base_cam = getattr(source, "T_base_cam", None)
    if T_base_cam is None and getattr(source, "calibration", None) is not None:
        T_base_cam = getattr(source.calibration, "T_base_cam", None)
    if T_base_cam is None:
        from runtime.commands.pose_args import robot_T_base_cam

        T_base_cam = robot_T_base_cam(args)
    fps = float(getattr(source, "fps", 30.0) or 30.0)
    if args.out.is_dir():
        raise ConfigError(f"--out {args.out}: is a folder; give the recording's file name, e.g. {args.out}/rec.mcap")
    with source:
        writer = McapWriter(args.out, T_base_cam=T_base_cam, fps=fps, overwrite=args.force)
        try:
            _record(source, writer, limit, args.timeout_s, T_base_cam)
            writer.close()
        except BaseException as exc:
            _abandon(writer, args.out, exc, keep=not _is_bag(source))
            if isinstance(exc, OSError) and exc.errno is not None:
                raise StorageError(
                    f"{args.out}: {exc.strerror or exc} after {writer.count} frames (errno {exc.errno}); "
                    f"{'the frames before are kept' if args.out.exists() else 'nothing was kept'}: free space or "
                    "record to another disk"
                ) from exc
            raise
    if writer.count == 0:
        args.out.unlink(missing_ok=True)
        raise RecordingError(f"{args.source}: gave no frames; nothing was recorded (and {args.out} not written): "
                             f"check the source with `dynam3d replay` (or the camera with `rs-enumerate-devices`)")
    print(f"recorded {writer.count} frames from {args.source} into {args.out} ({args.out.stat().st_size / 1e6:.1f} MB)")
    return 0


def _record(source, writer, limit: int | None, timeout_s: float, T_base_cam) -> None:
    # a live bar on a terminal only (tqdm turns itself off without a TTY, so logs and tests stay plain)
    with tqdm(total=limit, desc="record", unit="frame", disable=None, leave=False) as bar:
        _record_frames(source, writer, limit, timeout_s, T_base_cam, bar)


def _record_frames(source, writer, limit: int | None, timeout_s: float, T_base_cam, bar: tqdm) -> None:
    timeouts = 0
    while limit is None or writer.count < limit:
        try:
            frame = source.read(timeout_s)
        except EndOfStream:
            break
        except FrameTimeout as exc:
            timeouts += 1
            log.warning("%s (%d timeouts so far); still recording", exc, timeouts)
            continue
        if frame.T_world_cam is None and T_base_cam is not None and frame.T_world_base is not None:
            frame.T_world_cam = frame.T_world_base @ np.asarray(T_base_cam)
        writer.write_frame(frame)
        bar.update(1)
        for edit in frame.extras.get("edits", []) or []:
            writer.write_json("/sim/edits", frame.stamp_s, dict(edit))


def _is_bag(source) -> bool:
    from runtime.sources.ros_bag import RosBag

    return isinstance(source, RosBag)


def _abandon(writer, out: Path, exc: BaseException, keep: bool = True) -> None:
    """After a failure: finish the file if it holds frames (a valid, shorter recording), else remove it. A ROS 2
    bag's conversion (`keep` False) is removed whole: the bag is still there to convert again once fixed, and a
    shorter copy of it would pass for the whole."""
    try:
        writer.close()
    except Exception as close_exc:  # a full disk fails the summary too: the stream reader still reads the frames
        log.warning("%s: could not finish the file (%s); it is read back without its summary", out, close_exc)
        writer.abort()
    if writer.count == 0 or not keep:
        out.unlink(missing_ok=True)
    elif not isinstance(exc, KeyboardInterrupt):
        log.warning("%s: kept the %d frames recorded before the error", out, writer.count)
