"""Assembles a `Navigator` from command-line arguments: build, robot, source, base, memory; runs it; writes the run.

Everything a user can get wrong is checked before the base is enabled: the build's hashes and signatures, its compat
profile against the one asked for, the robot file, the memory file's fingerprint.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from firmware_bridge.errors import BridgeError
from runtime.artifacts.manifest import load_build
from runtime.artifacts.sessions import SessionFactory
from runtime.compat import CompatProfile, announce_compat, compat_origin, get_compat
from runtime.config.robot import RobotConfig, load_robot_config
from runtime.errors import ConfigError
from runtime.frames import Frame
from runtime.frames.prepare import chain_prepares
from runtime.loop.arming import ArmedBase, armed_up_front, ask_on_terminal, check_can_arm
from runtime.loop.finish import finish_run
from runtime.loop.navigator import Navigator, StepRecord, _host_monotonic
from runtime.loop.run_folder import RunFolder
from runtime.loop.shutdown import StopRequest
from runtime.loop.viz_web import web_spec
from runtime.policy.actions import MOVE_STEP_M, TURN_STEP_RAD
from runtime.poses.odometry_join import odometry_pose_join
from runtime.profiling import StageTimer
from runtime.safety.collision_monitor import CollisionMonitor
from runtime.safety.gate import ObstacleGate
from runtime.safety.mount_check import START_CLEAR_M, check_mount
from runtime.sources import FrameSource
from runtime.sources.open import is_recording_spec
from runtime.sources.registry import SourceOptions, source_plugin

log = logging.getLogger(__name__)

@dataclass
class Models:
    """The loaded stages of a build: one ORT session factory shared by perception, memory and policy."""

    sessions: SessionFactory
    memory: Any
    perception: Any
    policy: Any


def load_models(build: Any, profile: CompatProfile, providers: str = "cpu", max_steps: int = 50,
                llm_stall_s: float | None = None, memory_path: str | None = None,
                keep_memory: bool = False, memory_limits: Any = None) -> Models:
    """Sessions, memory (optionally loaded from `memory_path`), perception and policy of a verified build.

    `memory_limits` is the robot file's `[memory]` section (`MemoryLimits`); None keeps the reference's unbounded
    memory."""
    from runtime.memory.memory import Memory
    from runtime.memory.onnx_networks import OnnxMemoryNetworks
    from runtime.perception.stage import Perception
    from runtime.policy.policy import Policy, PolicyConfig

    sessions = SessionFactory(build, providers=[p.strip() for p in providers.split(",") if p.strip()])
    t0 = time.perf_counter()
    config = memory_limits.memory_config(build.feature_dim) if memory_limits is not None else None
    memory = Memory(OnnxMemoryNetworks.from_build(build, sessions), profile, config)
    memory.warm_up()
    if memory_path and Path(memory_path).exists():
        memory.load(memory_path)
        log.info("memory loaded from %s: %s", memory_path, memory.summary())
    elif memory_path and not keep_memory:
        raise ConfigError(f"memory file {memory_path} not found; build one with `dynam3d explore` or add --keep-memory")
    perception = Perception(sessions, profile)
    policy = Policy(build, sessions, PolicyConfig(step_limit=max_steps, stall_bound_s=llm_stall_s))
    log.info("models ready in %.1f s (providers: %s)", time.perf_counter() - t0, sessions.provider("decoder"))
    return Models(sessions, memory, perception, policy)


class Session(contextlib.ExitStack):
    """Owns everything opened for one run (source, base, a plugin's world and firmware); closes it in reverse."""


def _open_recording(path: str, prepare: Callable[[Frame], object] | None = None, poses=None,
                    world_up: str = "z", bag=None) -> FrameSource:
    """A recording as a frame source: MCAP file, TUM folder, RealSense .bag/.db3. File readers that decode in `read`
    decode the next frames on a worker thread, as a live camera's reader thread does on the robot, and `prepare`
    (the perception's) makes each frame's model input there too. `world_up_summary` says what `--world-up` found
    (None with `z`)."""
    from runtime.sources.open import open_recording
    from runtime.sources.read_ahead import ReadAhead

    # poses: `--poses FILE`, world_up: `--world-up` (runtime.commands.pose_args); bag: a ROS 2 bag's topics
    # (runtime.commands.bag_args)
    source = open_recording(path, poses=poses, world_up=world_up, bag=bag)
    summary = source.summary() if world_up != "z" and hasattr(source, "summary") else None
    if source.decodes_in_read:
        source = ReadAhead(source, prepare=prepare)
    source.world_up_summary = summary
    return source


def _open_live(robot: RobotConfig, args: argparse.Namespace, stack: Session, stop: StopRequest,
               prepare: Callable[[Frame], object] | None = None) -> tuple[FrameSource, object]:
    from runtime.sources.realsense_camera import RealSenseCamera

    source = stack.enter_context(RealSenseCamera(
        serial=robot.camera.serial or None, width=robot.camera.color_width, height=robot.camera.color_height,
        depth_width=robot.camera.depth_width, depth_height=robot.camera.depth_height, fps=robot.camera.fps,
        prepare=prepare,
    ))
    base = None
    if not args.dry_run:
        from firmware_bridge.factory import open_base

        base = stack.enter_context(open_base(robot.base.backend, channel=robot.base.channel,
                                             interface=robot.base.interface, limits=robot.base.base_limits()))
        base = ArmedBase(base, armed_up_front(getattr(args, "arm", False), robot.base.arm_at_start),
                         ask=lambda: ask_on_terminal(stop_requested=lambda: stop.requested))
    return source, base


def _open_lidar(robot: RobotConfig, port: str, stack: Session) -> Any:
    """The robot file's lidar (or the sim's twin on `port`), started and waiting for its first scan."""
    from runtime.sensors.lidar import RPLidar
    from runtime.sensors.lidar.points import LidarFeed

    mount = robot.lidar
    reader = RPLidar(port, mount.model, mount.baudrate, timeout_s=mount.timeout_s).start()
    stack.callback(reader.close)
    reader.read(mount.timeout_s)  # LidarTimeout (exit 1, with the fix) when it does not spin up
    log.info("lidar %s on %s: %s, health %s", mount.model, port, reader.info, reader.health)
    return LidarFeed(reader, mount)


def interactive_reset(base: Any) -> Any:
    """`on_halt` for a terminal: after a latched stop, wait for the operator to clear the cause and press Enter, then
    `reset()` the base (refused while the e-stop is still engaged). Without a terminal the episode ends instead."""

    def on_halt(reason: str) -> bool:
        if base is None or not sys.stdin.isatty():
            return False
        while True:
            print(f"base halted ({reason}): clear the cause, then press Enter to reset and go on (Ctrl-C ends the run)",
                  flush=True)
            if sys.stdin.readline() == "":
                return False
            try:
                base.reset()
                print("base reset; the loop goes on", flush=True)
                return True
            except BridgeError as exc:
                print(f"reset refused: {exc}", flush=True)

    return on_halt


def _print_step(record: StepRecord) -> None:
    print(record.line(), flush=True)


def _check_build(args: argparse.Namespace, mode: str) -> tuple[Any, CompatProfile]:
    """The verified build of `--build` and its compat profile (refused when `--compat` names another)."""
    build_dir = Path(args.build)
    if not (build_dir / "manifest.json").exists():
        hint = "make build-demo" if mode == "demo" else "dynam3d export --preset demo --out build/demo"
        raise ConfigError(f"no build at {build_dir} (manifest.json missing); create it with `{hint}`")
    build = load_build(build_dir)
    profile_name = args.compat or build.compat
    if profile_name != build.compat:
        raise ConfigError(
            f"build {build_dir} was exported for the '{build.compat}' profile, not '{profile_name}': its networks "
            f"expect that profile's inputs; re-export with --compat {profile_name} or drop --compat"
        )
    profile = get_compat(profile_name)
    announce_compat(profile, compat_origin(args.compat, build.weights_source))
    return build, profile


def _check_mount(args: argparse.Namespace, robot: RobotConfig) -> Any:
    """Before anything opens: a blind mount is refused here (a recording is replayed without moving anything)."""
    if is_recording_spec(args.source):
        return None
    mount = check_mount(robot.extrinsic.T_base_cam(), robot.camera.nominal_K(), robot.camera.color_width,
                        robot.camera.color_height, robot.body, robot.safety, where=robot.path)
    log.info("camera mount: floor visible from %.2f m ahead of the bumper", mount.blind_zone_m)
    log.info("safety: at the start the gate knows only what this first view shows; nothing may stand within "
             "%.1f m of the body beside or just ahead of it (README, Safety)", START_CLEAR_M)
    return mount


def _check_live_mount(robot: RobotConfig, source: Any) -> Any:
    """Again with the opened camera's own intrinsics (the first check used [camera] fx_px/fy_px); before any motion."""
    K = getattr(source, "K", None)
    if K is None:
        return None
    mount = check_mount(robot.extrinsic.T_base_cam(), K, robot.camera.color_width, robot.camera.color_height,
                        robot.body, robot.safety, where=f"{robot.path} (with the camera's own intrinsics)")
    log.info("camera mount with the camera's intrinsics (fx %.1f px): floor visible from %.2f m ahead of the bumper",
             float(K[0][0]), mount.blind_zone_m)
    return mount


def run_from_args(args: argparse.Namespace, mode: str, stop_on_action: bool = True) -> int:
    """`dynam3d run|profile|demo`: build everything, run one episode, write the run folder, print the profile."""
    web_spec(args)  # a bad --viz-bind or a lone --viz-hold is refused before anything opens
    if args.robot is None and args.source == "realsense":
        raise ConfigError("live runs need --robot ROBOT.toml (camera, T_base_cam, base link); see runtime/config/")
    if args.source == "realsense" and not args.dry_run and args.robot is not None:  # before anything opens
        check_can_arm(armed_up_front(getattr(args, "arm", False), load_robot_config(args.robot).base.arm_at_start))
    provider = None
    if getattr(args, "remote", None):  # perception, memory and policy on a `dynam3d serve` workstation
        from runtime.remote.robot_side import open_remote

        robot = load_robot_config(args.robot or "sim")
        max_steps = args.max_steps or robot.loop.max_steps
        mount = _check_mount(args, robot)
        provider, label = open_remote(args, robot, max_steps)
        memory = perception = policy = None
        prepare = provider.prepare  # the frame is compressed on the reader thread
    else:
        build, profile = _check_build(args, mode)
        robot = load_robot_config(args.robot or "sim")
        if robot.loop.compat and robot.loop.compat != build.compat:
            raise ConfigError(f"{robot.path}: [loop] compat = {robot.loop.compat!r}, but build {args.build} was "
                              f"exported for {build.compat!r}; use a {robot.loop.compat} build or remove the key")
        max_steps = args.max_steps or robot.loop.max_steps
        mount = _check_mount(args, robot)
        models = load_models(build, profile, args.providers, max_steps, robot.loop.llm_stall_s, args.memory,
                             args.keep_memory, robot.memory)
        memory, perception, policy = models.memory, models.perception, models.policy
        # opt-in ([loop] prepare_ahead): a reader thread makes the CLIP input and the memory's cell geometry ahead
        prepare = chain_prepares(perception.prepare, memory.prepare) if robot.loop.prepare_ahead else None
        label = f"{build.preset} build ({profile.name} profile)"
    timer = StageTimer()
    stop = StopRequest()
    viz = None
    # the handlers hold from before the base opens until the run is saved: a signal at any point is a clean stop
    try:
        with stop:
            with Session() as stack:
                if provider is not None:
                    stack.callback(provider.close)
                pose_of = None
                world_up = None  # what `--world-up` found for a recording (the live paths' world is the odometry's)
                contacts = None
                capture_time = None
                monitor_source = None
                lidar_port = robot.lidar.port or None
                T_base_cam = robot.extrinsic.T_base_cam()
                if args.source == "realsense":
                    source, base = _open_live(robot, args, stack, stop, prepare)
                    mount = _check_live_mount(robot, source) or mount
                    if base is None:  # the base is never opened, so it cannot have moved: the pose is the origin's
                        log.info("dry run: the base is not opened; frames are placed at a fixed pose")
                        pose_of = fixed_pose_join(T_base_cam)
                    else:
                        pose_of = odometry_pose_join(base, T_base_cam)
                elif is_recording_spec(args.source):
                    from runtime.commands.bag_args import bag_options
                    from runtime.commands.pose_args import pose_options, world_up_mode

                    # a recording's own T_base_cam wins unless --robot is given (the default robot file is the sim's)
                    robot_T = T_base_cam if args.robot is not None else None
                    source = stack.enter_context(_open_recording(args.source, prepare, pose_options(args, robot_T),
                                                                 world_up_mode(args), bag_options(args, robot_T)))
                    world_up = source.world_up_summary
                    base = None
                else:  # a plugin that simulates the robot too (the sim)
                    options = SourceOptions(scenario=getattr(args, "scenario", "static"), seed=args.seed,
                                            width=robot.camera.color_width, height=robot.camera.color_height,
                                            body=robot.body, lidar=robot.lidar if robot.lidar.enabled else None)
                    rig = source_plugin(args.source).open_closed_loop(options, robot.base.base_limits(), args.dry_run,
                                                                      stack)
                    source, base, pose_of, T_base_cam = rig.source, rig.base, rig.pose_of, rig.T_base_cam
                    contacts, monitor_source, lidar_port = rig.contacts, rig.monitor_source, rig.lidar_port
                    capture_time = _stamp_is_monotonic  # the sim stamps frames with time.monotonic at render
                run = RunFolder(args.runs_dir, name=mode)  # once the source is open: a failed start leaves no folder
                recorder = None
                if not args.no_record:
                    from runtime.sources.mcap_background import BackgroundMcapWriter
                    from runtime.sources.mcap_recording import McapWriter

                    # written on its own thread: a step hands its writes over and never waits for the disk
                    recorder = BackgroundMcapWriter(McapWriter(run.recording, T_base_cam=T_base_cam))
                    stack.callback(recorder.close)
                gate = ObstacleGate(T_base_cam, robot.body, robot.safety, MOVE_STEP_M, TURN_STEP_RAD)
                monitor = None
                if base is not None and not args.dry_run:
                    lidar = _open_lidar(robot, lidar_port, stack) if robot.lidar.enabled and lidar_port else None
                    monitor = CollisionMonitor(monitor_source or source, base, T_base_cam, robot.body, robot.safety,
                                               robot.base.base_limits().max_linear_mps, fps=robot.camera.fps,
                                               capture_time=capture_time or _host_monotonic, lidar=lidar)
                if args.viz:
                    viz = _open_viz(args, run, robot)
                    stack.callback(viz.stop_logging)  # the queue drained and the file flushed; a web view stays up
                navigator = Navigator(
                    source, perception, memory, policy, gate, args.instruction, base=base, timer=timer, stop=stop,
                    pose_of=pose_of, recorder=recorder,
                    dry_run=args.dry_run or base is None, frame_timeout_s=robot.camera.frame_timeout_s,
                    on_step=_print_step, viz=viz, on_halt=interactive_reset(base), monitor=monitor,
                    max_invalid_depth_frames=robot.camera.max_invalid_depth_frames, contacts=contacts,
                    capture_time=capture_time, provider=provider,
                )
                print(f"episode: {args.instruction!r} on {label}, "
                      f"source {args.source}, up to {max_steps} steps -> {run.path}", flush=True)
                extra = {"mount": mount.as_dict() if mount else None, "world_up": world_up}
                try:
                    result = navigator.run(max_steps, stop_on_action=stop_on_action)
                except BaseException as exc:  # the run folder is written for a failed episode too, then it propagates
                    partial = navigator.partial_result(f"error: {type(exc).__name__}: {exc}")
                    finish_run(partial, run, timer, memory, args, mode, {**extra, **_contacts(contacts)},
                            status="incomplete", provider=provider, viz=viz)
                    raise
                extra.update(_contacts(contacts))
                extra["control_thread_cpu_ms"] = navigator.cpu_ms
            code = finish_run(result, run, timer, memory, args, mode, extra, provider=provider, viz=viz)
            if viz is not None and args.viz_hold:
                viz.hold(stop)
            return code
    finally:
        if viz is not None:  # the web viewer goes with the process, never before the run is saved
            viz.close()


def _open_viz(args: argparse.Namespace, run: RunFolder, robot: RobotConfig) -> Any:
    """The rerun view of `--viz`: viz.rrd in the run folder, and a stream or a web viewer; the body and the
    monitor's zones drawn from the robot file."""
    from runtime.loop.viz import RerunViz
    from runtime.loop.viz_draw import SafetyZones

    stop_m, slow_m = robot.safety.zones_m(robot.base.base_limits().max_linear_mps)
    return RerunViz(run.path / "viz.rrd", connect=args.viz == "connect", web=web_spec(args),
                    zones=SafetyZones.of(robot.body, stop_m, slow_m), max_hz=args.viz_hz)


def fixed_pose_join(T_base_cam: Any) -> Callable[[Frame], Frame]:
    """Pose join for a dry run without a base: the robot stays where it started (the odometry origin)."""
    import numpy as np

    def join(frame: Frame) -> Frame:
        frame.T_world_base = np.eye(4)
        frame.T_world_cam = np.asarray(T_base_cam, dtype=np.float64).copy()
        return frame

    return join


def _stamp_is_monotonic(frame: Frame) -> float:
    return float(frame.stamp_s)


def _contacts(contacts: Callable[[], dict] | None) -> dict:
    if contacts is None:
        return {}
    snap = contacts()
    return {"contacts": snap["contacts"], "min_clearance_m": snap["min_clearance_m"], "contact_events": snap["events"]}
