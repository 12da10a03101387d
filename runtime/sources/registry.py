"""Frame sources by name: the runtime opens `realsense` and recordings itself, other sources register as plugins.

A plugin is a package that declares an entry point in the `dynam3d.sources` group (the sim does, in pyproject.toml)
whose target is a `SourcePlugin`. The runtime never imports a plugin by module name, so a robot install without the
sim still imports every runtime module, and a site can add its own source (a ROS topic, another camera) the same way.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any, Protocol

import numpy as np

from runtime.errors import ConfigError
from runtime.frames.frame import Frame
from runtime.sources.source import FrameSource

ENTRY_POINT_GROUP = "dynam3d.sources"


@dataclass(frozen=True)
class SourceOptions:
    """What a command line can say about a named source; a plugin ignores what it does not use."""

    scenario: str = "static"
    seed: int = 0
    width: int = 640
    height: int = 480
    num_frames: int | None = None
    body: Any = None  # the robot's footprint (length_m, width_m, height_m, origin_x_m, origin_y_m) for a simulated body
    lidar: Any = None  # the robot's `[lidar]` (runtime.config.lidar.LidarConfig): a simulator may emulate it


@dataclass
class ClosedLoop:
    """A source that simulates the robot as well: its frames, the base that moves it and the join of the two.

    `base` is None in a dry run; `pose_of` places a frame with the base's odometry; `T_base_cam` is the rig's mount;
    `contacts()` (a simulator with a body) returns {"contacts": count, "min_clearance_m": ...} so far;
    `monitor_source` is what the collision monitor reads while the base moves (None: `source` itself);
    `lidar_port` is the serial port of a simulated lidar that speaks the real one's protocol (None: no lidar).
    """

    source: FrameSource
    base: Any
    pose_of: Callable[[Frame], Frame] | None
    T_base_cam: np.ndarray
    contacts: Callable[[], dict] | None = None
    monitor_source: FrameSource | None = None
    lidar_port: str | None = None


class SourcePlugin(Protocol):
    """What a `dynam3d.sources` entry point provides."""

    name: str

    def open_frames(self, options: SourceOptions) -> FrameSource:
        """Frames only (for `record`, `replay`)."""

    def open_closed_loop(self, options: SourceOptions, limits: Any, dry_run: bool,
                         stack: contextlib.ExitStack) -> ClosedLoop:
        """Frames, base and pose join for `run` / `demo`; everything opened is registered on `stack`."""


_registered: dict[str, SourcePlugin] = {}


def register_source(plugin: SourcePlugin) -> None:
    """Make `plugin` available under `plugin.name` (entry points call this implicitly; tests may call it)."""
    _registered[plugin.name] = plugin


def _discover() -> None:
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in _registered:
            continue
        try:
            plugin = ep.load()
        except ImportError as exc:
            raise ConfigError(f"frame source {ep.name!r} ({ep.value}) could not be loaded: {exc}") from exc
        register_source(plugin() if isinstance(plugin, type) else plugin)


def source_plugin(name: str) -> SourcePlugin:
    """The plugin registered as `name`, or a `ConfigError` listing those that exist."""
    if name not in _registered:
        _discover()
    try:
        return _registered[name]
    except KeyError:
        known = ", ".join(sorted(_registered)) or "none"
        raise ConfigError(f"no frame source named {name!r} (registered: {known}); give 'realsense' or a recording "
                          "path, or install the package that provides it (the sim: pip install '.[sim]')") from None


def plugin_names() -> list[str]:
    """Names of every installed source plugin."""
    _discover()
    return sorted(_registered)
