"""`dynam3d base`: the bridge's bring-up command (`firmware_bridge.cli`) with `--robot R.toml`.

The robot file's `[base]` section gives the backend, interface and channel (flags given on the command line win) and
its limits (`limits_preset` plus `limits` overrides), which are passed to the bridge as `BaseLimits`; the bridge
never reads robot files. Motions still use the gentle bring-up caps unless `--full-speed`.
"""

from __future__ import annotations

import argparse

from firmware_bridge import cli as bridge_cli

HELP = bridge_cli.HELP


def add_arguments(parser: argparse.ArgumentParser) -> None:
    bridge_cli.add_arguments(parser)
    parser.add_argument("--robot", default=None,
                        help="robot TOML (or a shipped name): backend, channel and limits of its [base] section")


def main(args: argparse.Namespace) -> int:
    limits = None
    if args.robot is not None:
        from runtime.config.robot import load_robot_config

        base = load_robot_config(args.robot).base
        limits = base.base_limits()
        args.backend = args.backend or base.backend
        if not args.sim:
            args.channel = args.channel or base.channel
            if args.interface is None and base.interface != "serial":
                args.interface = base.interface
    return bridge_cli.main(args, limits=limits)
