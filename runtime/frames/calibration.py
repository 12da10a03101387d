"""`calibration.json` of a recording: colour intrinsics, depth scale, camera extrinsic on the base, resolution, fps.

TUM folders have no intrinsics file of their own; this one sits next to `rgb.txt` and is required by `TumFolder`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from runtime.errors import ConfigError, RecordingError

FORMAT = "dynam3d-calibration/1"


@dataclass
class Calibration:
    """What a reader needs besides the images. `depth_scale_m` is the original source's metres per raw unit."""

    width: int
    height: int
    K: np.ndarray
    depth_scale_m: float
    fps: float = 30.0
    T_base_cam: np.ndarray = field(default_factory=lambda: np.eye(4))
    distortion_model: str = "plumb_bob"
    distortion_coeffs: list[float] = field(default_factory=lambda: [0.0] * 5)
    depth_aligned_to_color: bool = True
    source: str = ""

    def __post_init__(self) -> None:
        self.K = np.asarray(self.K, dtype=np.float64)
        self.T_base_cam = np.asarray(self.T_base_cam, dtype=np.float64)
        if self.K.shape != (3, 3):
            raise ConfigError(f"calibration: K must be 3x3, got {self.K.shape}")
        if self.T_base_cam.shape != (4, 4):
            raise ConfigError(f"calibration: T_base_cam must be 4x4, got {self.T_base_cam.shape}")
        if self.width <= 0 or self.height <= 0:
            raise ConfigError(f"calibration: resolution must be positive, got {self.width}x{self.height}")
        if not self.depth_scale_m > 0:
            raise ConfigError(f"calibration: depth_scale_m must be > 0 (0.001 for a D435), got {self.depth_scale_m}")
        if not self.fps > 0:
            raise ConfigError(f"calibration: fps must be > 0, got {self.fps}")

    def to_dict(self) -> dict:
        return {
            "format": FORMAT,
            "width": int(self.width),
            "height": int(self.height),
            "fps": float(self.fps),
            "K": self.K.tolist(),
            "distortion_model": self.distortion_model,
            "distortion_coeffs": [float(c) for c in self.distortion_coeffs],
            "depth_scale_m": float(self.depth_scale_m),
            "tum_depth_units_per_m": 5000,
            "depth_aligned_to_color": bool(self.depth_aligned_to_color),
            "T_base_cam": self.T_base_cam.tolist(),
            "source": self.source,
        }

    @classmethod
    def from_dict(cls, d: dict, where: str = "calibration") -> Calibration:
        try:
            return cls(
                width=int(d["width"]),
                height=int(d["height"]),
                K=np.asarray(d["K"], dtype=np.float64),
                depth_scale_m=float(d["depth_scale_m"]),
                fps=float(d.get("fps", 30.0)),
                T_base_cam=np.asarray(d.get("T_base_cam", np.eye(4).tolist()), dtype=np.float64),
                distortion_model=str(d.get("distortion_model", "plumb_bob")),
                distortion_coeffs=[float(c) for c in d.get("distortion_coeffs", [0.0] * 5)],
                depth_aligned_to_color=bool(d.get("depth_aligned_to_color", True)),
                source=str(d.get("source", "")),
            )
        except KeyError as exc:
            raise RecordingError(f"{where}: missing key {exc}; expected width, height, K and depth_scale_m") from exc
        except (TypeError, ValueError, ConfigError) as exc:
            raise RecordingError(f"{where}: {exc}") from exc

    def save(self, path: Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: Path) -> Calibration:
        path = Path(path)
        if not path.exists():
            raise RecordingError(
                f"{path}: calibration.json is missing; a TUM folder needs one (intrinsics, depth_scale_m, "
                "T_base_cam): write it with `dynam3d export-tum` or copy one from a recording of the same camera"
            )
        try:
            d = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise RecordingError(f"{path}: not valid JSON ({exc}); regenerate it with `dynam3d export-tum`") from exc
        return cls.from_dict(d, where=str(path))
