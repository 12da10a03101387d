"""`dynam3d serve`: the workstation half of a split robot. Perception, memory and policy for robots over Zenoh."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from runtime.commands.loop_args import add_viz_arguments

HELP = "serve decisions to robots over Zenoh: perception, memory and policy on the workstation's GPU"
log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = (
        "example (workstation; the robot runs `dynam3d run --remote tcp/WORKSTATION:7447 --robot R.toml`):\n"
        "  dynam3d serve --build build/paper-int4 --providers cuda,cpu --listen tcp/0.0.0.0:7447 \\\n"
        "      --robots scout1 --server-id workstation --memory-dir memories --zenoh-config lan.json5"
    )
    parser.add_argument("--build", required=True, help="model build folder written by `dynam3d export`")
    parser.add_argument("--listen", default="tcp/127.0.0.1:7447",
                        help="Zenoh endpoint to listen on (default tcp/127.0.0.1:7447: this machine only)")
    parser.add_argument("--robots", required=True,
                        help="comma-separated robot ids this server answers (a robot file's [remote] robot_id); "
                             "frames from any other id are refused and logged")
    parser.add_argument("--server-id", default="workstation",
                        help="this server's id; robots accept decisions only from the id in their [remote] server_id")
    parser.add_argument("--memory-dir", default="memories",
                        help="one memory file per robot id (<robot_id>.d3m), saved after every step, reloaded on "
                             "restart")
    parser.add_argument("--providers", default="cpu",
                        help="onnxruntime providers in order of preference, comma separated: cpu, cuda, tensorrt")
    parser.add_argument("--zenoh-config", default=None,
                        help="Zenoh config file (TLS, access control; see runtime/remote/configs/lan.json5); default "
                             "runtime/remote/configs/loopback.json5 (no scouting)")
    add_viz_arguments(parser)
    parser.add_argument("--viz-robot", default=None,
                        help="with --viz: the robot id whose steps are drawn (default: the first of --robots)")
    for name, kind in (("exit-at-frame", int), ("fail-at-frame", int), ("delay-s", float), ("stamp-offset-s", float),
                       ("schema-version", int)):  # fault injection for the two-process tests
        parser.add_argument(f"--fault-{name}", type=kind, default=None, help=argparse.SUPPRESS)


def main(args: argparse.Namespace) -> int:
    from runtime.artifacts.manifest import load_build
    from runtime.artifacts.sessions import SessionFactory
    from runtime.compat import get_compat
    from runtime.errors import ConfigError
    from runtime.loop.shutdown import StopRequest
    from runtime.perception.stage import Perception
    from runtime.remote.robots import RobotTable
    from runtime.remote.server import Faults, Server
    from runtime.remote.transport import check_endpoint, check_id, make_config

    check_endpoint(args.listen, "--listen")
    robots = [check_id(r.strip(), "--robots entry") for r in args.robots.split(",") if r.strip()]
    if not robots:
        raise ConfigError("--robots names no robot id; give at least one, e.g. --robots scout1")
    check_id(args.server_id, "--server-id")
    from runtime.loop.viz_web import web_spec

    web = web_spec(args)
    viz_robot = args.viz_robot or robots[0]
    if args.viz and viz_robot not in robots:
        raise ConfigError(f"--viz-robot {viz_robot} is not in --robots ({', '.join(robots)}); name one of them")
    if not (Path(args.build) / "manifest.json").exists():
        raise ConfigError(f"no build at {args.build} (manifest.json missing); create it with `dynam3d export`")
    config = make_config(listen=[args.listen], config_file=args.zenoh_config)
    build = load_build(args.build)
    profile = get_compat(build.compat)
    sessions = SessionFactory(build, providers=[p.strip() for p in args.providers.split(",") if p.strip()])
    for name in build.artifacts:  # every session made and warmed now: the first answer (and a restart) is quick
        if str(build.path(name)).endswith(".onnx"):
            sessions.session(name)
    table = RobotTable(build, profile, sessions, Perception(sessions, profile), Path(args.memory_dir))
    faults = Faults(**{k: v for k, v in {
        "exit_at_frame": args.fault_exit_at_frame, "fail_at_frame": args.fault_fail_at_frame,
        "delay_s": args.fault_delay_s,
        "stamp_offset_s": args.fault_stamp_offset_s, "schema_version": args.fault_schema_version}.items()
        if v is not None})
    stop = StopRequest()
    with stop:
        for robot_id in robots:  # known robots' memories and policies ready before the first frame (or a restart)
            table.get(robot_id)
        viz = None
        if args.viz:
            from runtime.loop.viz import RerunViz

            Path(args.memory_dir).mkdir(parents=True, exist_ok=True)
            viz = RerunViz(Path(args.memory_dir) / f"viz-{args.server_id}.rrd", connect=args.viz == "connect", web=web,
                           max_hz=args.viz_hz)
        server = Server(table, args.server_id, robots, config, faults, viz=viz, viz_robot=viz_robot)
        try:
            server.serve_forever(stop)
        finally:
            server.close()
            if viz is not None:
                viz.close()
                log.info("viz: %s", viz.stats())
    print(f"server {args.server_id} stopped ({stop.signal_name}); memories in {args.memory_dir}", flush=True)
    return 0
