"""`dynam3d export-tum`: turn an MCAP recording into a TUM RGB-D folder (+ calibration.json, masks, odometry)."""

from __future__ import annotations

import argparse
import os
import shutil
from pathlib import Path

import numpy as np

from runtime.sources.mcap_recording import McapRecording

HELP = "convert an MCAP recording or a ROS 2 bag into a TUM RGB-D fixture folder"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from runtime.commands.bag_args import add_bag_args

    parser.add_argument("recording", type=Path,
                        help="an .mcap written by `dynam3d record`, or a ROS 2 bag (folder, .mcap, .db3)")
    parser.add_argument("--out", type=Path, required=True, help="output TUM folder")
    parser.add_argument("--force", action="store_true", help="replace --out if it exists")
    add_bag_args(parser)


def main(args: argparse.Namespace) -> int:
    from runtime.errors import RecordingError

    out = args.out
    if out.exists() and not out.is_dir():
        raise RecordingError(f"--out {out}: is a file; a TUM recording is a folder: give a folder path")
    if out.exists() and any(out.iterdir()) and not args.force:
        raise RecordingError(f"--out {out}: folder exists and is not empty; choose another --out or pass --force")
    recording = _open(args)
    # written next to --out under a hidden name and renamed at the end: a failure leaves --out as it was
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    try:
        count = _export(recording, tmp)
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except OSError as exc:
        from runtime.errors import StorageError

        raise StorageError(f"--out {out}: could not write the TUM folder ({exc.strerror or exc}"
                           f"{': ' + str(exc.filename) if exc.filename else ''}); nothing was changed: free space "
                           "or export to another disk") from exc
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    print(f"exported {count} frames from {args.recording} to {out}")
    return 0


def _open(args: argparse.Namespace):
    """The project's MCAP, or a ROS 2 bag (its topics and frames from the bag flags)."""
    from runtime.sources import bag_files

    path = Path(args.recording)
    if (path.is_dir() and (path / "metadata.yaml").exists()) or (
            path.suffix.lower() == ".mcap" and path.is_file() and not bag_files.is_own_mcap(path)) or (
            path.suffix.lower() == ".db3" and bag_files.is_ros_db3(path)):
        from runtime.commands.bag_args import bag_options
        from runtime.sources.ros_bag import RosBag

        return RosBag(path, bag_options(args))
    return McapRecording(path)


def _export(recording, root: Path) -> int:
    from runtime.frames.calibration import Calibration
    from runtime.sources.tum import TumWriter

    writer = None
    try:
        with recording:
            for frame in recording:
                if writer is None:
                    cal = recording.calibration
                    T_base_cam = cal.get("T_base_cam")
                    calibration = Calibration(
                        width=frame.width,
                        height=frame.height,
                        K=frame.K,
                        depth_scale_m=frame.depth_scale_m,
                        fps=float(cal.get("fps", 30.0)),
                        T_base_cam=np.eye(4) if T_base_cam is None else np.asarray(T_base_cam),
                        distortion_model=frame.extras.get("distortion_model", "plumb_bob"),
                        distortion_coeffs=list(frame.extras.get("distortion_coeffs", [0.0] * 5)),
                        source=str(cal.get("source", recording.name)),
                    )
                    writer = TumWriter(root, calibration, overwrite=True)
                writer.write(frame)
    finally:
        if writer is not None:
            writer.close()
    if writer is None:
        from runtime.errors import RecordingError

        raise RecordingError(f"{recording.path}: holds no frames; nothing to export")
    return writer.count
