"""`dynam3d robot check`: a robot file resolved key by key (value, unit, file or default) and what follows from it.

What follows: the camera's blind zone (the mount check the loop runs at start), the base limits the loop drives
with and the gentle caps of `dynam3d base`, the body's edges and the safety zones ahead of the bumper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from pathlib import Path

from firmware_bridge.limits import BaseLimits, gentle
from runtime.config.robot import _SECTIONS, ROBOTS_DIR, RobotConfig, load_robot_config
from runtime.errors import ConfigError
from runtime.safety.mount_check import blind_zone_m
from runtime.toml_compat import tomllib

# name suffix -> unit, longest first so `_radps2` wins over `_rad`
_UNITS = (("_radps2", "rad/s^2"), ("_mps2", "m/s^2"), ("_radps", "rad/s"), ("_mps", "m/s"), ("_rad", "rad"),
          ("_px", "px"), ("_m", "m"), ("_s", "s"))
_PLAIN_UNITS = {"color_width": "px", "color_height": "px", "depth_width": "px", "depth_height": "px", "fps": "Hz",
                "max_points": "points", "max_points_per_encoding": "points", "max_points_per_voxel": "points",
                "min_depth_points": "points", "min_memory_points": "points", "pixel_stride": "px",
                "max_invalid_depth_frames": "frames", "max_steps": "steps", "jpeg_quality": "%", "timeout_factor": "x",
                "error_mask": "bits"}


def unit_of(key: str) -> str:
    """The unit a key's name states (`stop_distance_m` -> m), or of a known plain key; "" for text and flags."""
    if key in _PLAIN_UNITS:
        return _PLAIN_UNITS[key]
    return next((unit for suffix, unit in _UNITS if key.endswith(suffix)), "")


@dataclass(frozen=True)
class ResolvedKey:
    section: str
    key: str
    value: object
    unit: str
    origin: str  # "file" or "default"

    def line(self) -> str:
        value = _fmt(self.value)
        where = f"[{self.section}] {self.key}" if self.section else self.key
        return f"  {where} = {value}{' ' + self.unit if self.unit else ''}  ({self.origin})"


def _fmt(value: object) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, tuple):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    if isinstance(value, str):
        return repr(value)
    return str(value)


def resolve_path(path: str | Path) -> Path:
    """The robot file a `--robot` value names (a bare name is a shipped file), as `load_robot_config` finds it."""
    p = Path(path)
    return ROBOTS_DIR / f"{path}.toml" if not p.suffix and not p.is_file() else p


def resolved_keys(robot: RobotConfig, data: dict) -> list[ResolvedKey]:
    """Every key of every section, with its value and whether the file set it."""
    out = [ResolvedKey("", "name", robot.name, "", "file" if "name" in data else "default")]
    for section in _SECTIONS:
        obj = getattr(robot, section)
        given = data.get(section, {})
        for f in fields(obj):
            out.append(ResolvedKey(section, f.name, getattr(obj, f.name), unit_of(f.name),
                                   "file" if f.name in given else "default"))
    return out


def _limits_line(limits: BaseLimits) -> str:
    return (f"{limits.name}: {limits.max_linear_mps:g} m/s, {limits.max_angular_radps:g} rad/s, "
            f"{limits.max_linear_accel_mps2:g} m/s^2, {limits.max_angular_accel_radps2:g} rad/s^2, "
            f"{limits.max_distance_m:g} m and {limits.max_angle_rad:.3g} rad per command, track {limits.track_m:g} m "
            f"({limits.track_source})")


def report(path: str | Path, fx_px: float | None = None, fy_px: float | None = None) -> tuple[list[str], list[str]]:
    """(lines to print, problems naming their key). Loading errors raise `ConfigError` naming the key.

    `fx_px`/`fy_px` (read from the connected camera) replace the file's for the mount check."""
    robot = load_robot_config(path)
    data = tomllib.loads(resolve_path(path).read_text())
    lines = [f"robot file {robot.path} ({robot.name}): every key, its value and unit, from the file or a default"]
    lines += [k.line() for k in resolved_keys(robot, data)]
    problems: list[str] = []
    cam = robot.camera
    if fx_px is not None and fy_px is not None:
        cam = replace(cam, fx_px=fx_px, fy_px=fy_px)
        lines.append(f"camera intrinsics from the connected camera: fx {fx_px:.1f} px, fy {fy_px:.1f} px")
    elif "fx_px" not in data.get("camera", {}):
        lines.append("camera intrinsics: [camera] fx_px/fy_px are the D435i's nominal 615 px at 640x480 (a default); "
                     "set them for another camera, or run `dynam3d robot check --from-camera` with it connected")
    blind = blind_zone_m(robot.extrinsic.T_base_cam(), cam.nominal_K(), cam.color_width, cam.color_height,
                         robot.body)
    seen = "never sees the floor ahead" if math.isinf(blind) else f"sees the floor from {blind:.2f} m ahead"
    lines.append(f"mount: the camera {seen} of the bumper (limit [safety] max_blind_zone_m = "
                 f"{robot.safety.max_blind_zone_m:g} m{', accepted larger' if robot.safety.accept_blind_zone else ''})")
    if blind > robot.safety.max_blind_zone_m and not robot.safety.accept_blind_zone:
        problems.append(f"[extrinsic] rpy_rad: the camera {seen} of the bumper, beyond [safety] max_blind_zone_m = "
                        f"{robot.safety.max_blind_zone_m:g} m; pitch the camera down or set [safety] "
                        "accept_blind_zone = true")
    limits = robot.base.base_limits()
    lines.append(f"base: {robot.base.backend} over {robot.base.interface} {robot.base.channel}")
    lines.append(f"base limits (the loop): {_limits_line(limits)}")
    lines.append(f"gentle limits (`dynam3d base` without --full-speed): {_limits_line(gentle(limits))}")
    body = robot.body
    lines.append(f"body: {body.length_m:g} x {body.width_m:g} x {body.height_m:g} m; from the base origin front "
                 f"{body.front_m:.3f} m, rear {body.rear_m:.3f} m, left {body.left_m:.3f} m, "
                 f"right {body.right_m:.3f} m")
    stop_m, slow_m = robot.safety.zones_m(limits.max_linear_mps)
    lines.append(f"safety: the gate stops {robot.safety.stop_distance_m:g} m before an obstacle; while moving the "
                 f"monitor stops within {stop_m:.2f} m and slows within {slow_m:.2f} m of the bumper")
    if robot.base.arm_at_start:
        lines.append("arming: [base] arm_at_start = true, so `dynam3d run` moves without asking (fenced areas only)")
    return lines, problems


def camera_intrinsics(width: int, height: int) -> tuple[float, float]:
    """fx, fy (px) of the connected RealSense's colour stream at `width` x `height`; `ConfigError` when none."""
    try:
        import pyrealsense2 as rs
    except ImportError:
        raise ConfigError("--from-camera: pyrealsense2 is not installed; install the [realsense] extra "
                          "(pip install 'dynam3d-edge[realsense]') or set [camera] fx_px/fy_px") from None
    ctx = rs.context()
    if len(ctx.query_devices()) == 0:
        raise ConfigError("--from-camera: no RealSense camera found; connect it (USB3) or set [camera] fx_px/fy_px")
    pipe, cfg = rs.pipeline(ctx), rs.config()
    cfg.enable_stream(rs.stream.color, width, height, rs.format.rgb8, 30)
    profile = pipe.start(cfg)
    try:
        intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        return float(intr.fx), float(intr.fy)
    finally:
        pipe.stop()
