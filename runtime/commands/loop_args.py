"""Arguments shared by `dynam3d run`, `profile` and `demo`, so the three commands read the same way."""

from __future__ import annotations

import argparse

from runtime.commands.arg_types import folder_path, non_negative_int, positive_int
from runtime.commands.bag_args import add_bag_args
from runtime.commands.pose_args import add_pose_arguments

DEFAULT_INSTRUCTION = (
    "Walk through the doorway into the next room, go past the table and stop next to the red box."
)


def add_loop_arguments(parser: argparse.ArgumentParser, build_required: bool = True) -> None:
    """Build, robot, source, memory, profile and output options of the navigation loop."""
    parser.add_argument("--build", required=build_required, default=None if build_required else "build/demo",
                        help="model build folder written by `dynam3d export` (verified against its manifest at start)")
    parser.add_argument("--robot", default=None,
                        help="robot TOML (camera, T_base_cam, base link, limits); a bare name picks a shipped file "
                             "(sim, scout_mini_d435i). Default: sim for --source sim, else required")
    parser.add_argument("--source", default="realsense",
                        help="realsense (live D435i), sim (closed loop in the simulated world), or a recording: "
                             ".mcap file, ROS 2 bag (folder, .mcap, .db3), TUM folder, RealSense .bag/.db3 file")
    add_pose_arguments(parser)
    add_bag_args(parser)
    parser.add_argument("--scenario", default="static", choices=("static", "dynamic"),
                        help="sim world scenario (with --source sim)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="sim world layout seed (with --source sim)")
    parser.add_argument("--instruction", default=DEFAULT_INSTRUCTION, help="the navigation instruction")
    parser.add_argument("--max-steps", type=positive_int, default=None,
                        help="episode step limit (default: robot config, 50)")
    parser.add_argument("--memory", default=None, help="start from a saved memory (.d3m, see `dynam3d explore`)")
    parser.add_argument("--keep-memory", action="store_true",
                        help="keep the memory across episodes of one scene: save it back to --memory at the end")
    parser.add_argument("--compat", dest="compat", default=None, choices=("reference", "paper"),
                        help="compat profile (default: the build's)")
    parser.add_argument("--providers", default="cpu",
                        help="onnxruntime providers in order of preference, comma separated: cpu, cuda, tensorrt")
    parser.add_argument("--dry-run", action="store_true", help="decide every step but never move the base")
    parser.add_argument("--runs-dir", default="runs", type=folder_path, help="where the run folder is created")
    parser.add_argument("--no-record", action="store_true", help="do not write recording.mcap into the run folder")
    parser.add_argument("--viz", nargs="?", const="save", default=None, choices=("save", "connect"),
                        help="log RGB, depth, memory points by instance, zone cells, path and actions with rerun into "
                             "viz.rrd in the run folder; `--viz connect` also streams to a running rerun viewer "
                             "(needs the [viz] extra)")
