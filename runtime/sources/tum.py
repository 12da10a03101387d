"""TUM RGB-D folders: reader (`TumFolder`, a FrameSource) and writer (`TumWriter`).

Layout (opens unchanged in Open3D, the TUM benchmark tools and evo):
  rgb/<t>.png (8-bit RGB), depth/<t>.png (16-bit, 5000 units per metre, aligned to colour), rgb.txt and depth.txt
  (`t path`), groundtruth.txt (`t tx ty tz qx qy qz qw`, camera in the world), plus our additions: calibration.json,
  optional mask/<t>.png + mask.txt (16-bit ground-truth instance ids, 0 = background) and odometry.txt (base in the
  world, same line format as groundtruth.txt). Stamps are written with 9 decimals, exactly.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np

from runtime.errors import EndOfStream, FrameError, PoseError, RecordingError
from runtime.frames.calibration import Calibration
from runtime.frames.depth_units import TUM_UNITS_PER_M, depth_m_to_raw, is_lossless, raw_to_depth_m
from runtime.frames.frame import Frame
from runtime.frames.images import read_rgb, read_u16, write_rgb, write_u16
from runtime.poses.poses import PoseSource, format_pose_line, read_pose_file
from runtime.poses.stamps import from_ns, ns_to_text, text_to_ns, to_ns
from runtime.sources.source import FrameSource

log = logging.getLogger(__name__)

TUM_DEPTH_SCALE_M = 1.0 / TUM_UNITS_PER_M


def _read_index(path: Path) -> list[tuple[int, str]]:
    """(stamp ns, relative path) of a TUM `rgb.txt`-style index.

    Stamps must not go backwards: frames are replayed in file order with poses interpolated at each stamp, so an
    out-of-order line would silently replay time backwards (an error rather than a warning: the frames after it would
    be placed, and culled against, out of order).
    """
    out: list[tuple[int, str]] = []
    prev_lineno = 0
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            if len(parts) != 2:
                raise ValueError(f"{len(parts)} fields")
            if "\x00" in parts[1] or parts[1].startswith("/") or ".." in Path(parts[1]).parts:
                raise ValueError("the file name must be a relative path inside the folder")
            ns = text_to_ns(parts[0])
        except ValueError as exc:
            raise RecordingError(f"{path}:{lineno}: expected 'timestamp filename', got {line!r} ({exc}); correct or "
                                 f"remove the line") from exc
        if out and ns < out[-1][0]:
            raise RecordingError(
                f"{path}:{lineno}: timestamp {parts[0]} goes back before line {prev_lineno} "
                f"({ns_to_text(out[-1][0])}); "
                f"sort the file by timestamp (e.g. `sort -n`, comment lines first) or remove the line"
            )
        out.append((ns, parts[1]))
        prev_lineno = lineno
    return out


def _pose_history(path: Path, name: str) -> PoseSource:
    try:
        return PoseSource(((from_ns(text_to_ns(t)), T) for t, T in read_pose_file(path)), name=str(path))
    except ValueError as exc:
        raise PoseError(f"{path}: bad timestamp ({exc}); write stamps as seconds, e.g. 1700000000.123456789") from exc


class TumFolder(FrameSource):
    """Read a TUM RGB-D folder frame by frame (ordered by rgb.txt).

    Depth is associated by nearest stamp within `max_dt_s` (TUM's associate.py uses 0.02 s); poses from
    groundtruth.txt / odometry.txt are interpolated at each colour stamp, and a frame outside the pose history is an
    error raised when the folder is opened. `min_valid_depth` > 0 makes a frame with less valid depth a `FrameError`
    naming its depth file; the reader moves past it, so the next `read` continues.
    """

    decodes_in_read = True

    def __init__(
        self,
        root: Path,
        calibration: Calibration | None = None,
        max_dt_s: float = 0.02,
        min_valid_depth: float = 0.0,
        poses: bool = True,
    ) -> None:
        self.root = Path(root)
        self.name = f"tum:{self.root}"
        if not self.root.is_dir():
            raise RecordingError(f"{self.root}: not a folder; a TUM recording is a folder with rgb.txt and depth.txt")
        self.calibration = calibration or Calibration.load(self.root / "calibration.json")
        self.min_valid_depth = min_valid_depth
        for name in ("rgb.txt", "depth.txt"):
            if not (self.root / name).exists():
                raise RecordingError(f"{self.root / name}: missing; a TUM folder needs rgb.txt and depth.txt")
        self._rgb = _read_index(self.root / "rgb.txt")
        if not self._rgb:
            raise RecordingError(f"{self.root / 'rgb.txt'}: lists no images; the folder holds no frames: list one "
                                 f"'timestamp rgb/NAME.png' line per image (or export one with `dynam3d export-tum`)")
        depth = _read_index(self.root / "depth.txt")
        self._depth = self._associate(depth, max_dt_s, "depth.txt")
        self._mask: list[str | None] = [None] * len(self._rgb)
        if (self.root / "mask").is_dir() and not (self.root / "mask.txt").exists():
            log.warning("%s: has a mask/ folder but no mask.txt index, so its masks are ignored; list them in "
                        "mask.txt ('t mask/<t>.png' per line) to use them", self.root)
        if (self.root / "mask.txt").exists():
            masks = dict(_read_index(self.root / "mask.txt"))
            self._mask = [masks.get(ns) for ns, _ in self._rgb]
        self.groundtruth = None
        self.odometry = None
        if poses and (self.root / "groundtruth.txt").exists():
            self.groundtruth = self._checked_poses(self.root / "groundtruth.txt")
        if poses and (self.root / "odometry.txt").exists():
            self.odometry = self._checked_poses(self.root / "odometry.txt")
        self._next = 0

    def _associate(self, other: list[tuple[int, str]], max_dt_s: float, what: str) -> list[str]:
        stamps = np.array([ns for ns, _ in other], dtype=np.int64)
        out = []
        for ns, rgb_path in self._rgb:
            if len(stamps) == 0:
                raise RecordingError(f"{self.root / what}: lists no images; list one 'timestamp path' line per image")
            j = int(np.argmin(np.abs(stamps - ns)))
            if abs(int(stamps[j]) - ns) > max_dt_s * 1e9:
                raise RecordingError(
                    f"{self.root / what}: no entry within {max_dt_s} s of colour image {rgb_path} "
                    f"(t={ns_to_text(ns)}); the folder is incomplete: re-export it or remove that line from rgb.txt"
                )
            out.append(other[j][1])
        return out

    def _checked_poses(self, path: Path) -> PoseSource:
        history = _pose_history(path, path.name)
        span = history.span_s
        outside = [i for i, (ns, _) in enumerate(self._rgb) if span is None or not span[0] <= from_ns(ns) <= span[1]]
        if outside:
            raise PoseError(
                f"{path}: {len(history)} poses for {len(self._rgb)} frames; frame {outside[0]} "
                f"(t={ns_to_text(self._rgb[outside[0]][0])}) and {len(outside) - 1} more lie outside the pose history "
                "and poses are never extrapolated: re-export the folder or delete those frames from rgb.txt"
            )
        return history

    def __len__(self) -> int:
        return len(self._rgb)

    def read(self, timeout_s: float = 1.0) -> Frame:
        if self._next >= len(self._rgb):
            raise EndOfStream(f"{self.name}: end of recording after {len(self._rgb)} frames")
        i = self._next
        self._next += 1
        return self.frame(i)

    def frame(self, i: int) -> Frame:
        """Frame `i` of rgb.txt (random access)."""
        ns, rgb_rel = self._rgb[i]
        cal = self.calibration
        rgb_path, depth_path = self.root / rgb_rel, self.root / self._depth[i]
        rgb = read_rgb(rgb_path)
        raw = read_u16(depth_path)
        if rgb.shape[:2] != (cal.height, cal.width):
            raise FrameError(
                f"{rgb_path}: colour is {rgb.shape[1]}x{rgb.shape[0]} but calibration.json says "
                f"{cal.width}x{cal.height}; fix the calibration or re-export the folder"
            )
        if raw.shape != rgb.shape[:2]:
            raise FrameError(
                f"{depth_path}: depth is {raw.shape[1]}x{raw.shape[0]} but colour is {rgb.shape[1]}x{rgb.shape[0]}; "
                "depth must be aligned to colour at the same resolution (align it before export)"
            )
        mask = None
        if self._mask[i] is not None:
            mask_path = self.root / self._mask[i]
            mask = read_u16(mask_path)
            if mask.shape != raw.shape:
                raise FrameError(f"{mask_path}: mask is {mask.shape}, colour is {rgb.shape[:2]}; re-export the folder")
        stamp_s = from_ns(ns)
        extras: dict = {"rgb_path": str(rgb_path), "depth_path": str(depth_path)}
        if self.odometry is not None:
            extras["T_world_base"] = self.odometry.pose_at(stamp_s)
        frame = Frame(
            T_world_base=extras.pop("T_world_base", None),
            rgb=rgb,
            depth_m=raw_to_depth_m(raw, TUM_DEPTH_SCALE_M),
            K=cal.K.copy(),
            stamp_s=stamp_s,
            depth_scale_m=cal.depth_scale_m,
            T_world_cam=self.groundtruth.pose_at(stamp_s) if self.groundtruth is not None else None,
            index=i,
            source=self.name,
            instance_mask=mask,
            extras=extras,
        )
        if self.min_valid_depth > 0 and frame.valid_depth_fraction < self.min_valid_depth:
            raise FrameError(
                f"{depth_path}: only {frame.valid_depth_fraction:.1%} of depth pixels are valid (need "
                f"{self.min_valid_depth:.0%}); the depth image is empty: check the depth stream or drop this frame"
            )
        return frame


class TumWriter:
    """Write frames into a TUM folder; the indexes are appended per frame so a crash leaves a readable folder.

    Depth is stored at 5000 units per metre; that is lossless for depth that is a multiple of 0.2 mm (e.g. a D435's
    1 mm units) and a warning is logged once otherwise.
    """

    def __init__(self, root: Path, calibration: Calibration | None = None, overwrite: bool = False) -> None:
        self.root = Path(root)
        if self.root.exists() and any(self.root.iterdir()):
            if not overwrite:
                raise RecordingError(f"{self.root}: folder exists and is not empty; choose another --out or --force")
            shutil.rmtree(self.root)
        (self.root / "rgb").mkdir(parents=True)
        (self.root / "depth").mkdir()
        self.calibration = calibration
        self.count = 0
        self._warned_lossy = False
        self._files: dict[str, object] = {}
        if calibration is not None:
            calibration.save(self.root / "calibration.json")

    def _append(self, name: str, header: str, line: str) -> None:
        f = self._files.get(name)
        if f is None:
            f = self._files[name] = open(self.root / name, "w")
            f.write(f"# {header}\n# written by dynam3d\n")
        f.write(line + "\n")

    def write(self, frame: Frame) -> None:
        if self.calibration is None:
            self.calibration = Calibration(
                width=frame.width, height=frame.height, K=frame.K, depth_scale_m=frame.depth_scale_m
            )
            self.calibration.save(self.root / "calibration.json")
        cal = self.calibration
        if (frame.height, frame.width) != (cal.height, cal.width):
            raise FrameError(
                f"{self.root}: frame {frame.index} is {frame.width}x{frame.height}, the folder is "
                f"{cal.width}x{cal.height}; one folder holds one resolution"
            )
        stamp = ns_to_text(to_ns(frame.stamp_s))
        name = f"{stamp}.png"
        write_rgb(self.root / "rgb" / name, frame.rgb)
        where = f"{self.root}: frame {frame.index}"
        if not self._warned_lossy and not is_lossless(frame.depth_m, TUM_DEPTH_SCALE_M):
            log.warning("%s: depth is not a multiple of 0.2 mm; TUM's 5000 units/m rounds it", where)
            self._warned_lossy = True
        write_u16(self.root / "depth" / name, depth_m_to_raw(frame.depth_m, TUM_DEPTH_SCALE_M, where))
        self._append("rgb.txt", "color images", f"{stamp} rgb/{name}")
        self._append("depth.txt", "depth images (16-bit PNG, 5000 units per metre)", f"{stamp} depth/{name}")
        if frame.instance_mask is not None:
            (self.root / "mask").mkdir(exist_ok=True)
            write_u16(self.root / "mask" / name, frame.instance_mask)
            self._append("mask.txt", "ground-truth instance ids (16-bit PNG, 0 = background)", f"{stamp} mask/{name}")
        if frame.T_world_cam is not None:
            self._append("groundtruth.txt", "timestamp tx ty tz qx qy qz qw (camera in world)",
                         format_pose_line(stamp, frame.T_world_cam, frame.extras.get("pose_tq", {}).get("T_world_cam")))
        T_world_base = frame.T_world_base
        if T_world_base is not None:
            self._append("odometry.txt", "timestamp tx ty tz qx qy qz qw (base in world)",
                         format_pose_line(stamp, np.asarray(T_world_base),
                                          frame.extras.get("pose_tq", {}).get("T_world_base")))
        self.count += 1

    def close(self) -> None:
        for f in self._files.values():
            f.close()  # type: ignore[attr-defined]
        self._files.clear()

    def __enter__(self) -> TumWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
