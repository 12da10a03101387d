"""`dynam3d export-tum`: turn an MCAP recording into a TUM RGB-D folder (+ calibration.json, masks, odometry)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

HELP = "convert an MCAP recording into a TUM RGB-D fixture folder"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", type=Path, help="an .mcap written by `dynam3d record`")
    parser.add_argument("--out", type=Path, required=True, help="output TUM folder")
    parser.add_argument("--force", action="store_true", help="replace --out if it exists")


def main(args: argparse.Namespace) -> int:
    from runtime.frames.calibration import Calibration
    from runtime.frames.mcap_recording import McapRecording
    from runtime.frames.tum import TumWriter

    recording = McapRecording(args.recording)
    writer = None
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
                writer = TumWriter(args.out, calibration, overwrite=args.force)
            writer.write(frame)
    if writer is None:
        from runtime.errors import RecordingError

        raise RecordingError(f"{args.recording}: holds no frames; nothing to export")
    writer.close()
    print(f"exported {writer.count} frames from {args.recording} to {args.out}")
    return 0
