"""`dynam3d run`: navigate with a build on a robot (live D435i), on a recording, or closed loop in the sim."""

from __future__ import annotations

import argparse

from runtime.commands.loop_args import add_loop_arguments, check_loop_usage
from runtime.commands.remote_args import add_remote_arguments, check_build_or_remote
from runtime.commands.start_checks import check_before_start

HELP = "navigate: live D435i, a recording or the sim, base over CAN or serial"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = (
        "examples:\n"
        "  dynam3d run --build build/demo --robot scout_mini_d435i --instruction 'go to the kitchen'\n"
        "  dynam3d run --build build/demo --source sim --scenario dynamic\n"
        "  dynam3d run --build build/demo --source tests/data/static --dry-run\n"
        "  dynam3d run --remote tcp/192.168.1.10:7447 --robot scout.toml --instruction 'go to the kitchen'"
    )
    add_loop_arguments(parser)
    add_remote_arguments(parser)


def main(args: argparse.Namespace) -> int:
    check_before_start(args)  # before the loop's imports, which need onnxruntime
    from runtime.loop.app import run_from_args

    check_loop_usage(args, "run")
    check_build_or_remote(args, "run")
    return run_from_args(args, mode="run")
