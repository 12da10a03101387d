"""Open a frame source from a command-line spec: `realsense`, a plugin name (e.g. `sim`), or a recording path."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from runtime.errors import RecordingError
from runtime.sources.registry import SourceOptions, plugin_names, source_plugin
from runtime.sources.source import FrameSource

if TYPE_CHECKING:
    from runtime.poses.pose_file import PoseFileOptions
    from runtime.sources.bag_topics import BagOptions

RECORDING_SUFFIXES = (".mcap", ".bag", ".db3")


def open_recording(path: Path, min_valid_depth: float = 0.0, poses: PoseFileOptions | None = None,
                   world_up: str = "z", bag: BagOptions | None = None) -> FrameSource:
    """The reader for a recording by its kind: the project's MCAP, a ROS 2 bag (folder, .mcap or .db3; `bag` names
    its topics and frames), a RealSense .bag/.db3, or a TUM folder; with `poses`, its frames are placed by that pose
    file (`--poses`); `world_up` (`--world-up`: z, auto, refuse) checks that the poses' world is z-up and aligns it or
    refuses (runtime.poses.world_up)."""
    source = _open_recording(Path(path), min_valid_depth, bag)
    try:
        if poses is not None:
            from runtime.poses.pose_file import PoseFileJoin

            source = PoseFileJoin(source, poses)
        if world_up != "z":
            from runtime.poses.world_up import WorldUpAlign

            source = WorldUpAlign(source, world_up)
        return source
    except BaseException:
        source.close()
        raise


def _open_recording(path: Path, min_valid_depth: float, bag: BagOptions | None = None) -> FrameSource:
    from runtime.sources import bag_files

    if not path.exists():
        raise RecordingError(f"{path}: no such file or folder; give an .mcap, .bag, .db3, a ROS 2 bag folder or a TUM "
                             "folder")
    suffix = path.suffix.lower()
    if ((path.is_dir() and (path / "metadata.yaml").exists())
            or (suffix == ".mcap" and path.is_file() and not bag_files.is_own_mcap(path))
            or (suffix == ".db3" and bag_files.is_ros_db3(path))):
        from runtime.sources.ros_bag import RosBag

        return RosBag(path, bag, min_valid_depth=min_valid_depth)
    if path.is_dir():
        from runtime.sources.tum import TumFolder

        return TumFolder(path, min_valid_depth=min_valid_depth)
    if suffix == ".mcap":
        from runtime.sources.mcap_recording import McapRecording

        return McapRecording(path, min_valid_depth=min_valid_depth)
    if suffix in (".bag", ".db3"):
        from runtime.sources.realsense_file import RealSenseFile

        return RealSenseFile(path, min_valid_depth=min_valid_depth)
    raise RecordingError(f"{path}: unknown recording type {suffix!r}; give an .mcap, .bag, .db3 or a TUM folder")


def is_recording_spec(spec: str) -> bool:
    """True when `spec` names a file or folder rather than a live or plugin source.

    A bare name that a plugin registered (e.g. `sim`) is the plugin, even where a folder of that name exists in the
    working directory; write `./sim` for such a folder."""
    if spec == "realsense":
        return False
    if Path(spec).suffix.lower() in RECORDING_SUFFIXES or "/" in spec or "\\" in spec:
        return True
    return spec not in plugin_names()


def open_source(spec: str, options: SourceOptions | None = None, bag: BagOptions | None = None) -> FrameSource:
    """A `FrameSource` for `spec`; RealSense and plugins are imported only when chosen."""
    options = options or SourceOptions()
    if spec == "realsense":
        from runtime.sources.realsense_camera import RealSenseCamera

        return RealSenseCamera(width=options.width, height=options.height)
    bare_name = Path(spec).suffix == "" and "/" not in spec
    if is_recording_spec(spec) and not (bare_name and not Path(spec).exists()):
        return open_recording(Path(spec), bag=bag)
    return source_plugin(spec).open_frames(options)  # a bare name that is neither a path nor a plugin: lists both
