"""Camera model of the sim: D435i colour and depth-stream intrinsics, the depth imager's offset from the colour one,
the base-to-camera extrinsic, and the OpenGL matrices that make pybullet render exactly the pinhole image those
describe (and turn its depth buffer back into metric z-depth)."""

from __future__ import annotations

import numpy as np

# D435i colour stream at 640x480 (typical factory values; fx ~ fy ~ 615, principal point near the centre).
D435I_WIDTH = 640
D435I_HEIGHT = 480
D435I_FX = 615.0
D435I_FY = 615.0
D435I_CX = 320.0
D435I_CY = 240.0

# D435 depth stream at 640x480 as the recording in tests/data/realsense/ calibrates it: fx 390, 79 deg wide and 63 tall
# (the colour stream: 55 x 42). The depth imager's optical frame in the colour optical frame, T_color_depth: that
# recording's translation (14 mm along the colour camera's x); its 0.7 deg rotation is left out (parallel imagers).
D435_DEPTH_FX = 390.43
D435_DEPTH_FY = 390.43
D435_DEPTH_CX = 331.39
D435_DEPTH_CY = 242.19
T_COLOR_DEPTH = np.array([[1.0, 0.0, 0.0, 0.01431], [0.0, 1.0, 0.0, 0.0006], [0.0, 0.0, 1.0, 0.00061],
                          [0.0, 0.0, 0.0, 1.0]])

# Optical frame (x right, y down, z forward) expressed in a REP 103 body frame (x forward, y left, z up).
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

# OpenGL camera (x right, y up, z backward) from the optical frame.
T_OPTICAL_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def d435i_K(width: int = D435I_WIDTH, height: int = D435I_HEIGHT) -> np.ndarray:
    """Colour intrinsics of a D435i at `width` x `height`, scaled from 640x480 (pixel centres at integer u, v)."""
    return _scaled_K(D435I_FX, D435I_FY, D435I_CX, D435I_CY, width, height)


def d435_depth_K(width: int = D435I_WIDTH, height: int = D435I_HEIGHT) -> np.ndarray:
    """Depth-stream intrinsics of a D435 at `width` x `height`, scaled from the recording's 640x480 calibration."""
    return _scaled_K(D435_DEPTH_FX, D435_DEPTH_FY, D435_DEPTH_CX, D435_DEPTH_CY, width, height)


def _scaled_K(fx: float, fy: float, cx: float, cy: float, width: int, height: int) -> np.ndarray:
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    sx = width / D435I_WIDTH
    sy = height / D435I_HEIGHT
    return np.array([[fx * sx, 0.0, (cx + 0.5) * sx - 0.5], [0.0, fy * sy, (cy + 0.5) * sy - 0.5], [0.0, 0.0, 1.0]])


def make_T_base_cam(height_m: float = 1.25, forward_m: float = 0.0, pitch_down_rad: float = 0.0) -> np.ndarray:
    """Camera extrinsic: optical frame `height_m` above the base origin, `forward_m` ahead, tilted down by the pitch."""
    c, s = np.cos(pitch_down_rad), np.sin(pitch_down_rad)
    R_pitch = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # positive pitch about base y tips x downward
    T = np.eye(4)
    T[:3, :3] = R_pitch @ R_BODY_OPTICAL
    T[:3, 3] = (forward_m, 0.0, height_m)
    return T


def gl_view_matrix(T_world_cam: np.ndarray) -> list[float]:
    """Column-major OpenGL view matrix (world -> GL camera) for an optical-frame camera pose."""
    T_world_gl = np.asarray(T_world_cam, dtype=np.float64) @ T_OPTICAL_GL
    return np.linalg.inv(T_world_gl).flatten(order="F").tolist()


def gl_projection_matrix(K: np.ndarray, width: int, height: int, near_m: float, far_m: float) -> list[float]:
    """Column-major OpenGL projection for pinhole `K` (OpenCV convention, pixel centres at integer u, v) as rendered by
    pybullet's TinyRenderer, which returns row 0 at the top.

    TinyRenderer samples column i at x = i and, after its row flip, row r at y = r + 1 of the top-down continuous
    image; hence cx unchanged and cy + 1 (measured: a box edge moved in 0.1 px steps flips pixel i exactly at u = i).
    """
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2] + 1.0
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * fx / width
    P[0, 2] = 1.0 - 2.0 * cx / width
    P[1, 1] = 2.0 * fy / height
    P[1, 2] = 2.0 * cy / height - 1.0
    P[2, 2] = -(far_m + near_m) / (far_m - near_m)
    P[2, 3] = -2.0 * far_m * near_m / (far_m - near_m)
    P[3, 2] = -1.0
    return P.flatten(order="F").tolist()


def linear_depth_m(depth_buffer: np.ndarray, near_m: float, far_m: float) -> np.ndarray:
    """Metric z-depth from an OpenGL [0, 1] depth buffer; 1.0 (nothing drawn) maps to +inf."""
    d = np.asarray(depth_buffer, dtype=np.float64)
    with np.errstate(divide="ignore"):
        z = far_m * near_m / (far_m - (far_m - near_m) * d)
    z[d >= 1.0] = np.inf
    return z


def deproject(K: np.ndarray, T_world_cam: np.ndarray, u: np.ndarray, v: np.ndarray, z_m: np.ndarray) -> np.ndarray:
    """World points [N,3] of pixels (u, v) with z-depth `z_m`."""
    x = (np.asarray(u, dtype=np.float64) - K[0, 2]) / K[0, 0] * z_m
    y = (np.asarray(v, dtype=np.float64) - K[1, 2]) / K[1, 1] * z_m
    pts = np.stack([x, y, np.asarray(z_m, dtype=np.float64), np.ones_like(x)], axis=-1)
    return (pts @ np.asarray(T_world_cam).T)[..., :3]
