"""`calibration.json` of a recording: colour intrinsics, depth scale, camera extrinsic on the base, resolution, fps.

TUM folders have no intrinsics file of their own; this one sits next to `rgb.txt` and is required by `TumFolder`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from runtime.errors import ConfigError, RecordingError
from runtime.frames.checks import check_depth_scale, check_finite_number, check_intrinsics

FORMAT = "dynam3d-calibration/1"
FIX = "; write it again with `dynam3d calibration write` (the camera's intrinsics) or `dynam3d export-tum`"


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
        where = "calibration"
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value <= 0:
                raise ConfigError(f"{where}: {name} must be a whole number of pixels > 0, got {value!r}")
        self.K = check_intrinsics(self.K, self.width, self.height, f"{where}: K", ConfigError)
        try:
            self.T_base_cam = np.asarray(self.T_base_cam, dtype=np.float64)
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: T_base_cam must be a 4x4 matrix of numbers") from None
        if self.T_base_cam.shape != (4, 4):
            raise ConfigError(f"{where}: T_base_cam must be 4x4, got {self.T_base_cam.shape}")
        if not np.isfinite(self.T_base_cam).all():
            raise ConfigError(f"{where}: T_base_cam has non-finite entries; write the camera's mounting")
        self.depth_scale_m = check_depth_scale(self.depth_scale_m, where, ConfigError)
        self.fps = check_finite_number(self.fps, "fps", where, ConfigError)
        if not self.fps > 0:
            raise ConfigError(f"{where}: fps must be > 0, got {self.fps}")
        if not all(isinstance(c, int | float) and math.isfinite(c) for c in self.distortion_coeffs):
            raise ConfigError(f"{where}: distortion_coeffs must be finite numbers, got {self.distortion_coeffs!r}")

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
        if not isinstance(d, dict):
            raise RecordingError(f"{where}: expected a JSON object with width, height, K and depth_scale_m{FIX}")
        try:
            return cls(
                width=d["width"],
                height=d["height"],
                K=d["K"],
                depth_scale_m=d["depth_scale_m"],
                fps=d.get("fps", 30.0),
                T_base_cam=d.get("T_base_cam", np.eye(4).tolist()),
                distortion_model=str(d.get("distortion_model", "plumb_bob")),
                distortion_coeffs=list(d.get("distortion_coeffs", [0.0] * 5)),
                depth_aligned_to_color=bool(d.get("depth_aligned_to_color", True)),
                source=str(d.get("source", "")),
            )
        except KeyError as exc:
            raise RecordingError(
                f"{where}: missing key {exc}; expected width, height, K and depth_scale_m{FIX}"
            ) from exc
        except (TypeError, ValueError) as exc:
            raise RecordingError(f"{where}: {exc}; fix the value or run `dynam3d calibration write`") from exc
        except ConfigError as exc:
            raise RecordingError(f"{where}: {str(exc).removeprefix('calibration: ')}{FIX}") from exc

    def save(self, path: Path) -> None:
        """Write calibration.json atomically (temporary file, then rename)."""
        from runtime.atomic_io import write_text_atomic

        write_text_atomic(Path(path), json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: Path) -> Calibration:
        path = Path(path)
        if not path.exists():
            raise RecordingError(
                f"{path}: calibration.json is missing; a TUM folder needs one (intrinsics, depth_scale_m, "
                "T_base_cam): write it with `dynam3d calibration write` (or `dynam3d export-tum` from an MCAP)"
            )
        try:
            d = json.loads(path.read_text())
        except (OSError, ValueError) as exc:  # ValueError: bad JSON or not UTF-8
            raise RecordingError(f"{path}: not valid JSON ({exc}); run `dynam3d calibration write`") from exc
        return cls.from_dict(d, where=str(path))
