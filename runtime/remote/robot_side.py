"""`dynam3d run --remote`: open the robot's Zenoh session and check the server before anything moves."""

from __future__ import annotations

import argparse
import dataclasses
import logging

from runtime.config.robot import RobotConfig
from runtime.errors import ConfigError
from runtime.remote.client import RemoteStepProvider
from runtime.remote.transport import check_endpoint, check_id, make_config

log = logging.getLogger(__name__)


def open_remote(args: argparse.Namespace, robot: RobotConfig, max_steps: int) -> tuple[RemoteStepProvider, str]:
    """The remote provider for `args.remote`, after the handshake (right server id, same schema), and a label for
    the episode line. Options that need the models here are refused."""
    check_endpoint(args.remote, "--remote")
    for option, value in (("--memory", args.memory), ("--keep-memory", args.keep_memory),
                          ("--compat", args.compat)):
        if value:
            raise ConfigError(f"{option} does not apply with --remote: the memory and the build are the server's "
                              "(see `dynam3d serve --memory-dir`); drop it")
    settings = robot.remote
    robot_id = check_id(settings.robot_id or robot.name, "[remote] robot_id (or the robot file's name)")
    config = make_config(connect=[args.remote], config_file=getattr(args, "zenoh_config", None))
    provider = RemoteStepProvider(config, robot_id, settings, max_steps, dataclasses.asdict(robot.memory))
    try:
        welcome = provider.hello()
    except BaseException:
        provider.close()
        raise
    label = (f"server {welcome['server_id']} at {args.remote} ({welcome.get('preset')} build, "
             f"{welcome.get('compat')} profile) as robot {robot_id}")
    return provider, label
