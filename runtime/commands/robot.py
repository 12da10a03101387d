"""`dynam3d robot check R.toml`: print a robot file resolved and what follows from it; exit 1 naming a bad key."""

from __future__ import annotations

import argparse
import sys

from runtime.errors import EXIT_ERROR, EXIT_OK

HELP = "check a robot file: every key resolved, the camera's blind zone, base limits, body and safety zones"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = ("example: dynam3d robot check runtime/config/robots/template.toml  (or a shipped name; "
                     "--from-camera reads the focal lengths from the connected RealSense)")
    sub = parser.add_subparsers(dest="robot_command", metavar="ACTION", required=True)
    check = sub.add_parser("check", help="print the resolved robot file and check it (exit 1 naming the bad key)",
                           description="Print every key of the robot file with its value, unit and origin (the file "
                                       "or a default), the camera's blind zone, the effective and gentle base limits, "
                                       "the body and the safety zones. Exit 0 when all is well, 1 naming the key of "
                                       "anything wrong.", formatter_class=parser.formatter_class)
    check.add_argument("robot", help="robot TOML file, or a shipped name (sim, scout_mini_d435i, kobuki)")
    check.add_argument("--from-camera", action="store_true",
                       help="read fx/fy from the connected RealSense instead of [camera] fx_px/fy_px")


def main(args: argparse.Namespace) -> int:
    from runtime.config.robot import load_robot_config
    from runtime.config.robot_report import camera_intrinsics, report

    fx = fy = None
    if args.from_camera:
        cam = load_robot_config(args.robot).camera
        fx, fy = camera_intrinsics(cam.color_width, cam.color_height)
    lines, problems = report(args.robot, fx, fy)
    print("\n".join(lines))
    for p in problems:
        print(f"dynam3d robot check: error: {p}", file=sys.stderr)
    if not problems:
        print("ok: the robot file is valid")
    return EXIT_ERROR if problems else EXIT_OK
