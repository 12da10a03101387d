"""`dynam3d calibration write`: write a TUM folder's `calibration.json` from the camera's intrinsics.

A TUM RGB-D folder has no intrinsics file of its own; `TumFolder` needs this one next to `rgb.txt`. The values are
checked as every reader checks them (positive focal lengths, principal point inside the image, depth scale in metres
per unit), and the file is written atomically.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from runtime.commands.arg_types import float_in, positive_float, positive_int

HELP = "write a TUM folder's calibration.json from fx fy cx cy, resolution and depth scale"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    w = sub.add_parser("write", help="create calibration.json from the camera's intrinsics",
                       description="Write a TUM folder's calibration.json from fx fy cx cy, resolution and depth "
                                   "scale.",
                       formatter_class=parser.formatter_class)
    w.add_argument("target", type=Path, help="a TUM folder (writes FOLDER/calibration.json) or a .json path")
    for name in ("fx", "fy"):
        w.add_argument(f"--{name}", type=positive_float, required=True, help=f"focal length {name} in pixels")
    w.add_argument("--cx", type=float_in(0.0), required=True, help="principal point x in pixels")
    w.add_argument("--cy", type=float_in(0.0), required=True, help="principal point y in pixels")
    w.add_argument("--width", type=positive_int, required=True, help="colour width in pixels")
    w.add_argument("--height", type=positive_int, required=True, help="colour height in pixels")
    w.add_argument("--depth-scale-m", type=positive_float, required=True,
                   help="metres per raw depth unit of the original camera: 0.001 for a D435 (TUM's own PNGs "
                        "are read at 5000 units per metre whatever this says)")
    w.add_argument("--fps", type=positive_float, default=30.0, help="frame rate in Hz")
    w.add_argument("--force", action="store_true", help="replace an existing calibration.json")
    parser.epilog = "example: dynam3d calibration write tum/ --fx 615 --fy 615 --cx 319.5 --cy 239.5 --width 640 " \
                    "--height 480 --depth-scale-m 0.001"


def main(args: argparse.Namespace) -> int:
    from runtime.errors import ConfigError
    from runtime.frames.calibration import Calibration

    path = args.target / "calibration.json" if args.target.is_dir() else args.target
    if path.suffix.lower() != ".json":
        raise ConfigError(f"{path}: give a TUM folder or a path ending in .json")
    if path.exists() and not args.force:
        raise ConfigError(f"{path}: exists; pass --force to replace it")
    K = np.array([[args.fx, 0.0, args.cx], [0.0, args.fy, args.cy], [0.0, 0.0, 1.0]])
    try:
        cal = Calibration(width=args.width, height=args.height, K=K, depth_scale_m=args.depth_scale_m, fps=args.fps,
                          source="dynam3d calibration write")
    except ConfigError as exc:
        raise ConfigError(f"{path}: {str(exc).removeprefix('calibration: ')}; give the camera's intrinsics as its "
                          f"driver reports them (`rs-enumerate-devices -c` for a RealSense)") from None
    cal.save(path)
    print(f"wrote {path}: {args.width}x{args.height}, fx={args.fx:g} fy={args.fy:g} cx={args.cx:g} cy={args.cy:g}, "
          f"depth_scale_m={args.depth_scale_m:g}")
    return 0
