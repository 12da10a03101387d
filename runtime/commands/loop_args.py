"""Arguments shared by `dynam3d run`, `profile` and `demo`, so the three commands read the same way."""

from __future__ import annotations

import argparse

from runtime.commands.arg_types import folder_path, non_negative_int, nonblank_text, positive_float, positive_int
from runtime.commands.bag_args import add_bag_args
from runtime.commands.pose_args import add_pose_arguments
from runtime.loop.viz_rate import DEFAULT_MAX_HZ as DEFAULT_VIZ_HZ
from runtime.loop.viz_web import LOOPBACK, viz_mode

DEFAULT_INSTRUCTION = (
    "Walk through the doorway into the next room, go past the table and stop next to the red box."
)


def add_loop_arguments(parser: argparse.ArgumentParser, build_required: bool = True) -> None:
    """Build, robot, source, memory, profile and output options of the navigation loop."""
    parser.add_argument("--build", required=build_required, default=None if build_required else "build/demo",
                        help="model build folder written by `dynam3d export` (verified against its manifest at start)")
    parser.add_argument("--robot", default=None,
                        help="robot TOML (camera, T_base_cam, base link, limits); a bare name picks a shipped file "
                             "(sim, scout_mini_d435i, kobuki). Required with --source realsense; default: sim.toml "
                             "for --source sim and for recordings (whose own T_base_cam places base poses)")
    parser.add_argument("--source", default="realsense",
                        help="realsense (live D435i), sim (closed loop in the simulated world), or a recording: "
                             ".mcap file, ROS 2 bag (folder, .mcap, .db3), TUM folder, RealSense .bag/.db3 file")
    add_pose_arguments(parser)
    add_bag_args(parser)
    parser.add_argument("--scenario", default="static", choices=("static", "dynamic"),
                        help="sim world scenario (with --source sim)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="sim world layout seed (with --source sim)")
    parser.add_argument("--instruction", default=None, type=nonblank_text,
                        help="the navigation instruction; required with --source realsense (a live camera and a real "
                             f"base); default for the sim and recordings: {DEFAULT_INSTRUCTION!r}")
    parser.add_argument("--max-steps", type=positive_int, default=None,
                        help="episode step limit (default: robot config, 50)")
    parser.add_argument("--memory", default=None, help="start from a saved memory (.d3m, see `dynam3d explore`)")
    parser.add_argument("--keep-memory", action="store_true",
                        help="keep the memory across episodes of one scene: save it back to --memory at the end")
    parser.add_argument("--compat", dest="compat", default=None, choices=("reference", "paper"),
                        help="check that the build was exported for this compat profile (a build serves one "
                             "profile; re-export with `dynam3d export --compat` to change it). Default: the build's")
    parser.add_argument("--providers", default="cpu",
                        help="onnxruntime providers in order of preference, comma separated: cpu, cuda, tensorrt")
    parser.add_argument("--dry-run", action="store_true", help="decide every step but never move the base")
    parser.add_argument("--arm", action="store_true",
                        help="arm a real base at start: its first motion goes out without asking (default: ask for "
                             "Enter on the terminal before the first motion; [base] arm_at_start in the robot file)")
    parser.add_argument("--runs-dir", default="runs", type=folder_path, help="where the run folder is created")
    parser.add_argument("--no-record", action="store_true", help="do not write recording.mcap into the run folder")
    add_viz_arguments(parser)


def add_viz_arguments(parser: argparse.ArgumentParser) -> None:
    """`--viz [save|connect|web[:PORT]]`, `--viz-bind`, `--viz-hold`, `--viz-hz` (run, profile, demo and serve)."""
    parser.add_argument("--viz", nargs="?", const="save", default=None, type=viz_mode,
                        metavar="save|connect|web[:PORT]",
                        help="log colour, depth, segments, the memory (points by instance, boxes, zones), map, path, "
                             "decisions, gate and monitor and per-stage latency with rerun into viz.rrd in the run "
                             "folder; `connect` also streams to a running rerun viewer; `web[:PORT]` serves rerun's "
                             "web viewer on PORT (default 9090) and its stream on PORT+1 for a browser (needs the "
                             "[viz] extra)")
    parser.add_argument("--viz-bind", default=LOOPBACK, metavar="ADDR",
                        help="address the web view listens on (default 127.0.0.1: this machine only; the view has "
                             "no authentication)")
    parser.add_argument("--viz-hold", action="store_true",
                        help="with --viz web: keep serving the view after the episode until Ctrl-C")
    parser.add_argument("--viz-hz", type=positive_float, default=DEFAULT_VIZ_HZ, metavar="HZ",
                        help=f"with --viz: draw at most HZ steps a second (default {DEFAULT_VIZ_HZ:g}); a step not "
                             "drawn yet is replaced by the next (counted as dropped), the last step is always drawn")


def check_loop_usage(args: argparse.Namespace, command: str) -> None:
    """After parsing: a live camera (and the real base it drives) needs an explicit instruction; elsewhere the sim's
    sentence is the default. Raises `UsageError` (exit 2)."""
    from runtime.errors import UsageError

    if args.source == "realsense" and args.robot is None:
        return  # refused at start naming --robot (exit 1), before the instruction matters
    if args.instruction is None:
        if args.source == "realsense":
            raise UsageError(f"dynam3d {command} --source realsense drives a real base: say where to go with "
                             "--instruction '...' (the sim's default sentence is only used with --source sim or a "
                             "recording)")
        args.instruction = DEFAULT_INSTRUCTION
