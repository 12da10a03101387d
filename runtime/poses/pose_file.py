"""Join a pose file to any recording (`--poses FILE`): a RealSense `.bag` has no poses, a TUM folder or MCAP may
lack them or carry others.

A pose file is a TUM trajectory (`t tx ty tz qx qy qz qw` per line) or an MCAP with `/camera/pose` or `/base/pose`
(an odometry recording). `poses_frame` says what a TUM file's poses place: `camera` (T_world_cam, TUM's groundtruth
convention) or `base` (T_world_base, odometry; the camera is placed with `T_base_cam`). An MCAP says it by topic.
Poses are interpolated at each frame's stamp, never extrapolated: a frame outside the file's span is a `PoseError`
naming both spans.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from runtime.errors import ConfigError, PoseError
from runtime.frames.frame import Frame
from runtime.poses.poses import PoseSource, read_pose_file
from runtime.poses.stamps import from_ns, text_to_ns
from runtime.sources.source import FrameSource


@dataclass(frozen=True)
class PoseFileOptions:
    """What `--poses` asks for: the file, what its poses place, and the camera's mounting for base poses."""

    path: Path
    frame: str = "camera"  # camera | base (TUM files; an MCAP says it by topic)
    T_base_cam: np.ndarray | None = None


def load_pose_history(options: PoseFileOptions) -> tuple[PoseSource, str]:
    """(history, "camera" | "base") of a pose file."""
    path = Path(options.path)
    if options.frame not in ("camera", "base"):
        raise ConfigError(f"--poses-frame must be camera or base, got {options.frame!r}")
    if not path.is_file():
        raise PoseError(f"{path}: pose file not found (give a TUM trajectory .txt or an odometry .mcap)")
    if path.suffix.lower() == ".mcap":
        return _mcap_history(path)
    try:
        samples = [(from_ns(text_to_ns(t)), T) for t, T in read_pose_file(path)]
    except ValueError as exc:
        raise PoseError(f"{path}: bad timestamp ({exc}); write stamps as seconds, e.g. 1700000000.123456789") from exc
    history = PoseSource(samples, name=str(path))
    if len(history) < 1:
        raise PoseError(f"{path}: holds no poses; write one 't tx ty tz qx qy qz qw' line per pose")
    return history, options.frame


def _mcap_history(path: Path) -> tuple[PoseSource, str]:
    from runtime.sources.mcap_decode import pose
    from runtime.sources.mcap_recording import BASE_POSE_TOPIC, CAM_POSE_TOPIC, McapRecording

    samples: dict[str, list] = {CAM_POSE_TOPIC: [], BASE_POSE_TOPIC: []}
    with McapRecording(path) as rec:
        for topic, _schema, ns, msg in rec._iter_messages():
            if topic in samples:
                samples[topic].append((from_ns(ns), pose(msg, f"{path} t={ns} ns {topic}")))
    topic = CAM_POSE_TOPIC if samples[CAM_POSE_TOPIC] else BASE_POSE_TOPIC
    if not samples[topic]:
        raise PoseError(f"{path}: has no {CAM_POSE_TOPIC} or {BASE_POSE_TOPIC} messages; record odometry into it")
    return PoseSource(samples[topic], name=f"{path}:{topic}"), "camera" if topic == CAM_POSE_TOPIC else "base"


class PoseFileJoin(FrameSource):
    """A `FrameSource` whose frames get their poses from a pose file (replacing any the recording carries)."""

    def __init__(self, source: FrameSource, options: PoseFileOptions) -> None:
        self.source = source
        self.history, self.frame_kind = load_pose_history(options)
        self.T_base_cam = None if options.T_base_cam is None else np.asarray(options.T_base_cam, dtype=np.float64)
        if self.frame_kind == "base" and self.T_base_cam is None:
            cal = getattr(source, "calibration", None)
            T = getattr(cal, "T_base_cam", None) if cal is not None else None
            if T is None and isinstance(cal, dict):
                T = cal.get("T_base_cam")
            if T is None:
                raise ConfigError(f"{options.path}: base poses need the camera's mounting (T_base_cam), which this "
                                  "recording lacks: use camera poses (--poses-frame camera), or give --robot FILE")
            self.T_base_cam = np.asarray(T, dtype=np.float64)
        self.name = f"{source.name}+poses:{options.path}"
        self.decodes_in_read = source.decodes_in_read
        self.calibration = getattr(source, "calibration", None)

    def read(self, timeout_s: float = 1.0) -> Frame:
        frame = self.source.read(timeout_s)
        try:
            T = self.history.pose_at(frame.stamp_s)
        except PoseError as exc:
            raise PoseError(f"frame {frame.index} of {self.source.name} (t={frame.stamp_s:.6f} s): {exc}") from None
        frame.extras.pop("pose_tq", None)  # the recording's own poses are replaced
        if self.frame_kind == "camera":
            frame.T_world_cam = T
            frame.T_world_base = None if self.T_base_cam is None else T @ np.linalg.inv(self.T_base_cam)
        else:
            frame.T_world_base = T
            frame.T_world_cam = T @ self.T_base_cam
        return frame

    def close(self) -> None:
        self.source.close()
