"""Open a frame source from a command-line spec: `sim`, `realsense`, or a path (.mcap, .bag, .db3, TUM folder)."""

from __future__ import annotations

from pathlib import Path

from runtime.errors import ConfigError, RecordingError
from runtime.frames.source import FrameSource


def open_recording(path: Path, min_valid_depth: float = 0.0) -> FrameSource:
    """The reader for a recording by its kind: MCAP file, RealSense .bag/.db3, or TUM folder."""
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"{path}: no such file or folder; give an .mcap, .bag, .db3 or a TUM folder")
    if path.is_dir():
        from runtime.frames.tum import TumFolder

        return TumFolder(path, min_valid_depth=min_valid_depth)
    suffix = path.suffix.lower()
    if suffix == ".mcap":
        from runtime.frames.mcap_recording import McapRecording

        return McapRecording(path, min_valid_depth=min_valid_depth)
    if suffix in (".bag", ".db3"):
        from runtime.frames.realsense_file import RealSenseFile

        return RealSenseFile(path, min_valid_depth=min_valid_depth)
    raise RecordingError(f"{path}: unknown recording type {suffix!r}; give an .mcap, .bag, .db3 or a TUM folder")


def open_source(
    spec: str,
    scenario: str = "static",
    seed: int = 0,
    width: int = 640,
    height: int = 480,
    num_frames: int | None = None,
) -> FrameSource:
    """A `FrameSource` for `spec`; the sim and RealSense are imported only when chosen."""
    if spec == "sim":
        try:
            from sim.source import SimFrameSource
        except ModuleNotFoundError as exc:
            raise ConfigError(f"--source sim needs the [sim] extra (pybullet): {exc}") from exc
        return SimFrameSource(scenario=scenario, seed=seed, width=width, height=height, num_frames=num_frames)
    if spec == "realsense":
        from runtime.frames.realsense_camera import RealSenseCamera

        return RealSenseCamera(width=width, height=height)
    return open_recording(Path(spec))
