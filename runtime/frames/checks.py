"""Checks every reader applies at its boundary, so a NaN stamp, a zero focal length or a zero quaternion is refused
where it is read (naming the file, line or topic) instead of failing deep in the memory or in scipy."""

from __future__ import annotations

import math

import numpy as np

from runtime.errors import Dynam3DError

MAX_DEPTH_SCALE_M = 0.1  # metres per raw unit; above this the value is almost surely units per metre (1000, 5000)


def check_finite_number(value: object, what: str, where: str, error: type[Dynam3DError]) -> float:
    """`value` as a float; `error` naming `where` and `what` when it is not a finite number."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise error(f"{where}: {what} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise error(f"{where}: {what} must be finite, got {v}")
    return v


def check_stamp(stamp_s: float, where: str, error: type[Dynam3DError]) -> float:
    """A finite, non-negative time stamp in seconds."""
    v = check_finite_number(stamp_s, "the time stamp", where, error)
    if v < 0:
        raise error(f"{where}: the time stamp must be >= 0 s, got {v}")
    return v


def check_pose_tq(t: np.ndarray, q: np.ndarray, where: str, error: type[Dynam3DError]) -> None:
    """Finite translation, finite quaternion (x y z w) of usable length (an all-zero quaternion is no rotation)."""
    t, q = np.asarray(t, dtype=np.float64), np.asarray(q, dtype=np.float64)
    if not np.isfinite(t).all():
        raise error(f"{where}: translation {t.tolist()} is not finite; fix or drop that pose")
    if not np.isfinite(q).all():
        raise error(f"{where}: quaternion {q.tolist()} is not finite; fix or drop that pose")
    norm = float(np.linalg.norm(q))
    if not 0.5 <= norm <= 2.0:
        raise error(f"{where}: quaternion {q.tolist()} has length {norm:.3g}, a rotation needs length 1 "
                    "(qx qy qz qw); fix or drop that pose")


def check_intrinsics(K: np.ndarray, width: int, height: int, where: str, error: type[Dynam3DError]) -> np.ndarray:
    """A 3x3 pinhole matrix with finite, positive focal lengths and the principal point inside the image."""
    try:
        K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    except (TypeError, ValueError):
        raise error(f"{where}: K must be 3x3 numbers [[fx,0,cx],[0,fy,cy],[0,0,1]]") from None
    if not np.isfinite(K).all():
        raise error(f"{where}: K has non-finite entries {K.tolist()}; write the camera's intrinsics")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if not (fx > 0 and fy > 0):
        raise error(f"{where}: focal lengths must be > 0 pixels, got fx={fx:g}, fy={fy:g}; write the camera's "
                    "intrinsics (`dynam3d calibration write --fx ... --fy ...`)")
    if not (0 <= cx <= width and 0 <= cy <= height):
        raise error(f"{where}: principal point ({cx:g}, {cy:g}) lies outside the {width}x{height} image; "
                    "check cx, cy and the resolution")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]):
        raise error(f"{where}: K's last row must be [0, 0, 1], got {K[2].tolist()}")
    return K


def check_depth_scale(depth_scale_m: object, where: str, error: type[Dynam3DError]) -> float:
    """Metres per raw depth unit, in (0, 0.1]; a value like 1000 or 5000 is units per metre and is refused."""
    v = check_finite_number(depth_scale_m, "depth_scale_m", where, error)
    if not 0 < v <= MAX_DEPTH_SCALE_M:
        hint = f" ({v:g} looks like units per metre: write {1 / v:g})" if v > MAX_DEPTH_SCALE_M else ""
        raise error(f"{where}: depth_scale_m must be metres per raw unit in (0, {MAX_DEPTH_SCALE_M}] (0.001 for a "
                    f"D435, 0.0002 for TUM's 5000 units per metre), got {v:g}{hint}")
    return v
