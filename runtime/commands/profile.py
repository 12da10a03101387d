"""`dynam3d profile`: run the loop for N steps and report where every millisecond goes, stage by stage."""

from __future__ import annotations

import argparse

from runtime.commands.arg_types import positive_int
from runtime.commands.loop_args import add_loop_arguments

HELP = "run the loop N steps and print per-stage latency, trace and chart"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_loop_arguments(parser)
    parser.add_argument("--steps", type=positive_int, default=10,
                        help="number of steps to time (after one warm-up step)")


def main(args: argparse.Namespace) -> int:
    from runtime.loop.app import run_from_args

    args.max_steps = args.steps + 1
    return run_from_args(args, mode="profile", stop_on_action=False)
