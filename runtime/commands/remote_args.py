"""`--remote` and `--zenoh-config` of `dynam3d run` and `profile`: decide on a `dynam3d serve` workstation."""

from __future__ import annotations

import argparse

from runtime.errors import ConfigError


def add_remote_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options; `--build` becomes optional (with --remote the build is the server's)."""
    for action in parser._actions:  # argparse has no public way to relax an option added elsewhere
        if action.dest == "build":
            action.required = False
    parser.add_argument("--remote", default=None, metavar="tcp/HOST:PORT",
                        help="decide on a `dynam3d serve` workstation at this Zenoh endpoint: the robot keeps the "
                             "camera, odometry, base, safety gate and run folder ([remote] of the robot file)")
    parser.add_argument("--zenoh-config", default=None,
                        help="Zenoh config file for --remote (TLS, access control; see "
                             "runtime/remote/configs/lan.json5); default: no scouting, the --remote endpoint only")


def check_build_or_remote(args: argparse.Namespace, command: str) -> None:
    """One of --build and --remote is needed."""
    if args.build is None and args.remote is None:
        raise ConfigError(f"dynam3d {command} needs --build BUILD (or --remote tcp/HOST:PORT to decide on a "
                          "workstation running `dynam3d serve`)")
