"""`RobotConfig`: camera, extrinsic, body, base link, safety and loop limits of one robot, read from TOML and validated.

Every field has a default that matches a D435i on an AgileX Scout Mini, so a robot file only states what differs.
Validation happens in `__post_init__`, before the camera opens or the base is enabled, and names the field to fix.
"""

from __future__ import annotations

import math
import types
import typing
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from firmware_bridge.errors import BridgeError
from firmware_bridge.factory import check_limits
from firmware_bridge.limits import BaseLimits, get_base_limits
from runtime.config.lidar import LidarConfig
from runtime.errors import ConfigError
from runtime.remote.settings import RemoteConfig
from runtime.safety.config import SafetyConfig
from runtime.safety.footprint import Footprint
from runtime.toml_compat import tomllib

if TYPE_CHECKING:
    from runtime.memory.config import MemoryConfig

ROBOTS_DIR = Path(__file__).parent / "robots"


def _check_positive(section: str, obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (isinstance(value, int | float) and value > 0):
            raise ConfigError(f"[{section}] {name} must be a number > 0, got {value!r}")


@dataclass(frozen=True)
class CameraConfig:
    """RealSense streams; depth is aligned to colour, so the colour resolution is the frame resolution."""

    serial: str = ""  # empty: the first camera found
    color_width: int = 640
    color_height: int = 480
    depth_width: int = 848
    depth_height: int = 480
    fps: int = 30
    frame_timeout_s: float = 1.0
    # nominal colour focal lengths at 640x480 (D435i), for the mount check before the camera opens
    fx_px: float = 615.0
    fy_px: float = 615.0
    max_invalid_depth_frames: int = 10  # this many frames in a row without usable depth end the episode

    def __post_init__(self) -> None:
        _check_positive("camera", self, "color_width", "color_height", "depth_width", "depth_height", "fps",
                        "frame_timeout_s", "fx_px", "fy_px")
        n = self.max_invalid_depth_frames
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 10000:
            raise ConfigError(f"[camera] max_invalid_depth_frames must be a whole number in [1, 10000], got {n!r}")

    def nominal_K(self) -> np.ndarray:
        """Pinhole K at the colour resolution from `fx_px`/`fy_px` (given at 640x480), principal point centred."""
        sx, sy = self.color_width / 640.0, self.color_height / 480.0
        return np.array([[self.fx_px * sx, 0.0, self.color_width / 2 - 0.5],
                         [0.0, self.fy_px * sy, self.color_height / 2 - 0.5], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class ExtrinsicConfig:
    """`T_base_cam` as translation (m) and roll/pitch/yaw (rad) of the camera's body frame (x fwd, y left, z up)."""

    xyz_m: tuple[float, float, float] = (0.1, 0.0, 1.25)
    rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if len(self.xyz_m) != 3 or len(self.rpy_rad) != 3:
            raise ConfigError("[extrinsic] xyz_m and rpy_rad need 3 numbers each")
        if not all(math.isfinite(v) for v in (*self.xyz_m, *self.rpy_rad)):
            raise ConfigError("[extrinsic] xyz_m and rpy_rad must be finite")

    def T_base_cam(self) -> np.ndarray:
        """Base <- camera optical frame (x right, y down, z forward)."""
        # roll about x, then pitch about y, then yaw about z, all about the fixed base axes (REP 103 rpy)
        R_base_body = Rotation.from_euler("xyz", self.rpy_rad).as_matrix()
        R_body_optical = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
        T = np.eye(4)
        T[:3, :3] = R_base_body @ R_body_optical
        T[:3, 3] = self.xyz_m
        return T


@dataclass(frozen=True)
class BaseConfig:
    """Which wire the base speaks and which named limits (speeds, timing) apply; `limits` overrides its fields.

    Limits live in one place, `firmware_bridge.limits`: the bridge clips to them and reports every clip.
    """

    backend: str = "agilex"  # agilex (CAN) | kobuki (serial)
    interface: str = "socketcan"  # python-can interface for CAN backends: socketcan | slcan | virtual; serial: kobuki
    channel: str = "can0"  # CAN channel or serial device
    limits_preset: str = "scout_mini"  # firmware_bridge.limits: scout_mini, scout2, tracer, kobuki, test
    limits: dict = field(default_factory=dict)  # e.g. {max_linear_mps = 0.4}
    # true: `dynam3d run` moves without asking for an arming first (--arm or Enter); for a fenced test area only
    arm_at_start: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.arm_at_start, bool):
            raise ConfigError(f"[base] arm_at_start must be true or false, got {self.arm_at_start!r}")
        if self.backend not in ("agilex", "kobuki"):
            raise ConfigError(f"[base] backend must be 'agilex' or 'kobuki', got {self.backend!r}")
        if self.interface not in ("socketcan", "slcan", "virtual", "serial"):
            raise ConfigError(f"[base] interface must be socketcan, slcan, virtual or serial, got {self.interface!r}")
        self.base_limits()  # validates the name and the overrides now, before anything moves
        named = get_base_limits(self.limits_preset)
        for key, value in self.limits.items():
            if key.startswith("max_") and isinstance(value, int | float) and value > getattr(named, key, math.inf):
                raise ConfigError(
                    f"[base] limits.{key} = {value} exceeds the {self.limits_preset!r} base's own limit "
                    f"({getattr(named, key)}); a robot file may lower the named limits, not raise them"
                )

    def base_limits(self) -> BaseLimits:
        """The named limits with this robot's overrides applied."""
        try:
            named = get_base_limits(self.limits_preset)
            return check_limits(self.backend, named.with_(**self.limits) if self.limits else named)
        except BridgeError as exc:
            raise ConfigError(f"[base] {exc}") from None
        except TypeError as exc:
            raise ConfigError(f"[base] limits: {exc}") from None


@dataclass(frozen=True)
class LoopConfig:
    """Episode limits and watchdogs."""

    max_steps: int = 50
    llm_stall_s: float = 60.0
    compat: str = ""  # empty: whatever the build was exported for; else the build must be this profile (a check)
    # make the CLIP input and the memory's cell geometry on the reader thread, ahead of each step. Off by default:
    # `make bench-loop` (`prepare_p95_gain_ms`) showed no p95 benefit under load for about 3 ms of work per step
    prepare_ahead: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.prepare_ahead, bool):
            raise ConfigError(f"[loop] prepare_ahead must be true or false, got {self.prepare_ahead!r}")
        _check_positive("loop", self, "max_steps", "llm_stall_s")
        if self.compat not in ("", "reference", "paper"):
            raise ConfigError(f"[loop] compat must be 'reference', 'paper' or empty (the build's), got {self.compat!r}")


@dataclass(frozen=True)
class MemoryLimits:
    """Bounds for a long run; absent = the reference's behaviour (no bound). See `runtime.memory.MemoryConfig`.

    `max_points` caps the stored patch points (oldest evicted first); `max_points_per_encoding` caps the member points
    an instance re-encoding sees, so its encoder call stops growing with the instance (attention over N points);
    `max_points_per_voxel` keeps at most that many points (the newest) per cube of `density_voxel_m`, so the map of
    rooms the robot stays in stops growing (`runtime.memory.density`).
    """

    max_points: int | None = None
    max_points_per_encoding: int | None = None
    max_points_per_voxel: int | None = None
    density_voxel_m: float = 0.25

    def __post_init__(self) -> None:

        for name in ("max_points", "max_points_per_encoding", "max_points_per_voxel"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int)):
                raise ConfigError(f"[memory] {name} must be a whole number, got {value!r}")
        v = self.density_voxel_m
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ConfigError(f"[memory] density_voxel_m must be a finite number of metres, got {v!r}")
        try:
            self.memory_config(768)
        except ConfigError as exc:
            raise ConfigError(f"[memory] {str(exc).removeprefix('memory.')}") from None

    def memory_config(self, feature_dim: int) -> MemoryConfig:
        """The memory's configuration for a build of `feature_dim`, these limits applied."""
        from runtime.memory.config import MemoryConfig

        return MemoryConfig(feature_dim=feature_dim, max_points=self.max_points,
                            max_points_per_encoding=self.max_points_per_encoding,
                            max_points_per_voxel=self.max_points_per_voxel,
                            density_voxel_m=float(self.density_voxel_m))


@dataclass(frozen=True)
class RobotConfig:
    """Everything the loop needs to know about one robot."""

    name: str = "robot"
    path: str = "robot config"  # the file it was read from, for error messages
    camera: CameraConfig = field(default_factory=CameraConfig)
    extrinsic: ExtrinsicConfig = field(default_factory=ExtrinsicConfig)
    base: BaseConfig = field(default_factory=BaseConfig)
    body: Footprint = field(default_factory=Footprint)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    memory: MemoryLimits = field(default_factory=MemoryLimits)
    remote: RemoteConfig = field(default_factory=RemoteConfig)  # dynam3d run --remote (runtime/remote/settings.py)
    lidar: LidarConfig = field(default_factory=LidarConfig)  # a 2D lidar beside the camera (runtime/config/lidar.py)


_SECTIONS = {"camera": CameraConfig, "extrinsic": ExtrinsicConfig, "base": BaseConfig, "body": Footprint,
             "safety": SafetyConfig, "loop": LoopConfig, "memory": MemoryLimits, "remote": RemoteConfig,
             "lidar": LidarConfig}


def _type_error(key: str, want: str, value: object) -> ConfigError:
    return ConfigError(f"{key} must be {want}, got {type(value).__name__} {value!r:.40}")


def _check_value(key: str, hint: object, value: object) -> None:
    """`value` (from TOML) fits the field's annotation: int, float, str, bool, tuple[float, ...], dict, X | None."""
    args = typing.get_args(hint)
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return
        options = [a for a in args if a is not type(None)]
        if len(options) == 1:
            return _check_value(key, options[0], value)
        return
    if hint is bool:
        if not isinstance(value, bool):
            raise _type_error(key, "true or false", value)
    elif hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _type_error(key, "a whole number", value)
    elif hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise _type_error(key, "a finite number", value)
    elif hint is str:
        if not isinstance(value, str):
            raise _type_error(key, "a string", value)
    elif hint is dict or origin is dict:
        if not isinstance(value, dict):
            raise _type_error(key, "a table ({k = v, ...})", value)
    elif origin is tuple:
        if not isinstance(value, list | tuple):
            raise _type_error(key, f"a list of {len(args)} numbers", value)
        if args and args[-1] is not Ellipsis and len(value) != len(args):
            raise _type_error(key, f"a list of {len(args)} numbers", value)
        for i, v in enumerate(value):
            _check_value(f"{key}[{i}]", args[0] if args[-1] is Ellipsis else args[i], v)


def check_section_types(section: str, cls: type, values: dict) -> None:
    """Check every value of a robot-file section against its dataclass field's type (so new sections are covered)."""
    hints = typing.get_type_hints(cls)
    for key, value in values.items():
        if key in hints:
            _check_value(f"[{section}] {key}", hints[key], value)


ROBOT_FILE_FIX = "correct it in the robot file (the shipped ones in runtime/config/robots/ show every key and its unit)"


def _with_fix(where: str, exc: Exception) -> ConfigError:
    """`where: message; what to do` for a bad value of a robot file."""
    return ConfigError(f"{where}: {exc}; {ROBOT_FILE_FIX}")


def robot_config_from_dict(data: dict, where: str = "robot config") -> RobotConfig:
    """Build a `RobotConfig` from parsed TOML; unknown sections or keys are errors (typos must not pass silently)."""
    unknown = set(data) - set(_SECTIONS) - {"name"}
    if unknown:
        raise ConfigError(f"{where}: unknown section(s) {sorted(unknown)}; remove them or fix the spelling (known: "
                          f"{sorted(_SECTIONS)})")
    if not isinstance(data.get("name", "robot"), str):
        raise ConfigError(f"{where}: name must be a string, got {data['name']!r:.40}; write it in quotes")
    kwargs: dict = {"name": str(data.get("name", "robot")), "path": where}
    for section, cls in _SECTIONS.items():
        raw = data.get(section, {})
        if not isinstance(raw, dict):
            raise ConfigError(f"{where}: {section} must be a [{section}] table, got {type(raw).__name__} {raw!r:.40}; "
                              f"put its keys under a [{section}] line")
        values = dict(raw)
        known = {f.name for f in fields(cls)}
        bad = set(values) - known
        if bad:
            raise ConfigError(f"{where}: [{section}] has unknown key(s) {sorted(bad)}; remove them or fix the "
                              f"spelling (known: {sorted(known)})")
        try:
            check_section_types(section, cls, values)
        except ConfigError as exc:
            raise _with_fix(where, exc) from None
        for key in ("xyz_m", "rpy_rad"):
            if key in values:
                values[key] = tuple(float(v) for v in values[key])
        try:
            kwargs[section] = cls(**values)
        except TypeError as exc:
            raise _with_fix(where, ConfigError(f"[{section}] {exc}")) from None
        except ConfigError as exc:
            raise _with_fix(where, exc) from None
    return RobotConfig(**kwargs)


def load_robot_config(path: str | Path) -> RobotConfig:
    """Read a robot TOML file; a bare name (e.g. `sim`) refers to a file shipped in runtime/config/robots/."""
    p = Path(path)
    if not p.suffix and not p.is_file():
        p = ROBOTS_DIR / f"{path}.toml"
    if not p.is_file():
        shipped = sorted(x.stem for x in ROBOTS_DIR.glob("*.toml"))
        raise ConfigError(f"robot config {path} not found; give a TOML path or one of {shipped}")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"robot config {p}: not valid TOML ({exc}); fix the line it names") from None
    return robot_config_from_dict(data, where=str(p))
