"""`dynam3d demo`: the embedded default. A closed-loop episode in the sim world on the demo build.

The AgileX simulated firmware runs on a python-can virtual bus; the loop's motion commands move the sim robot, and
the sim renders the next frame from where it ended up. The demo build has a real SmolLM2-135M LLM and small
random-weight encoders, so the actions show the pipeline working, not a trained navigator.
"""

from __future__ import annotations

import argparse

from runtime.commands.loop_args import add_loop_arguments, check_loop_usage
from runtime.commands.start_checks import check_before_start

HELP = "the embedded default: closed-loop episode in the sim on the demo build"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_loop_arguments(parser, build_required=False)
    parser.set_defaults(source="sim")


def check_sim_only(args: argparse.Namespace) -> None:
    """The demo never drives a real base: another source or a robot file with a real link is `dynam3d run`'s job."""
    from runtime.config.robot import load_robot_config
    from runtime.errors import UsageError

    if args.source != "sim":
        raise UsageError(f"dynam3d demo runs in the sim only, not on --source {args.source}; for a camera or a "
                         f"recording use `dynam3d run --source {args.source} --robot ROBOT.toml --instruction '...'`")
    if args.robot is not None:
        robot = load_robot_config(args.robot)
        if robot.base.interface != "virtual":
            raise UsageError(f"dynam3d demo runs in the sim only, but --robot {args.robot} drives a real base "
                             f"({robot.base.backend} on {robot.base.channel}); drop --robot, or use `dynam3d run "
                             f"--robot {args.robot} --instruction '...'` to navigate on it")


def main(args: argparse.Namespace) -> int:
    check_sim_only(args)
    check_loop_usage(args, "demo")
    check_before_start(args)  # after the usage checks, before the loop's imports, which need onnxruntime
    from runtime.loop.app import run_from_args

    return run_from_args(args, mode="demo")
