"""`dynam3d demo`: the embedded default. A closed-loop episode in the sim world on the demo build.

The AgileX simulated firmware runs on a python-can virtual bus; the loop's motion commands move the sim robot, and
the sim renders the next frame from where it ended up. The demo build has a real SmolLM2-135M LLM and small
random-weight encoders, so the actions show the pipeline working, not a trained navigator.
"""

from __future__ import annotations

import argparse

from runtime.commands.loop_args import add_loop_arguments
from runtime.commands.start_checks import check_before_start

HELP = "the embedded default: closed-loop episode in the sim on the demo build"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_loop_arguments(parser, build_required=False)
    parser.set_defaults(source="sim")


def main(args: argparse.Namespace) -> int:
    check_before_start(args)  # before the loop's imports, which need onnxruntime
    from runtime.loop.app import run_from_args

    return run_from_args(args, mode="demo")
