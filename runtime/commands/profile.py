"""`dynam3d profile`: run the loop for N steps and report where every millisecond goes, stage by stage.

A dry run unless `--move`: profiling is not navigating, so the base is never opened by default and `stop.` decisions
do not end the run (it times N steps)."""

from __future__ import annotations

import argparse

from runtime.commands.arg_types import positive_int
from runtime.commands.loop_args import add_loop_arguments, check_loop_usage
from runtime.commands.remote_args import add_remote_arguments, check_build_or_remote
from runtime.commands.start_checks import check_before_start

HELP = "run the loop N steps and print per-stage latency, trace and chart"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_loop_arguments(parser)
    for action in parser._actions:  # profile counts --steps; a dry run is its default (--move opens the base)
        if action.dest == "max_steps":
            action.help = "not used by profile: give --steps N (the run is N + 1 steps with the warm-up)"
        elif action.dest == "dry_run":
            action.help = "the default for profile (the base is never opened); give --move to drive it instead"
    parser.add_argument("--steps", type=positive_int, default=10,
                        help="number of steps to time (after one warm-up step)")
    parser.add_argument("--move", action="store_true",
                        help="open the base and execute the decisions (default: dry run, the base is never opened)")
    add_remote_arguments(parser)


def main(args: argparse.Namespace) -> int:
    from runtime.errors import UsageError
    from runtime.loop.app import run_from_args

    if args.max_steps is not None:
        raise UsageError(f"profile times --steps N (here {args.steps}); drop --max-steps {args.max_steps}")
    if args.dry_run and args.move:
        raise UsageError("--dry-run and --move contradict each other: profile is a dry run unless --move")
    check_loop_usage(args, "profile")
    check_build_or_remote(args, "profile")
    check_before_start(args)  # after the usage checks, before the loop's imports, which need onnxruntime
    args.max_steps = args.steps + 1
    if not args.move:
        args.dry_run = True
    return run_from_args(args, mode="profile", stop_on_action=False)
