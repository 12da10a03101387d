"""runtime.frames.align against the frozen pre-optimisation implementation (tests/align_reference.py): the same
arrays, bit for bit, on the real D435 recording, on a bag with unaligned depth, and on the cases that stress the
z-buffer and the rounding (pixel boundaries hit exactly, occlusions, one valid pixel, the largest raw value)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from runtime.frames.align import align_depth_to_color
from runtime.frames.depth_units import depth_m_to_raw
from tests.align_reference import reference_align

BROWN_CONRADY = np.array([0.12, -0.25, 0.0012, -0.0009, 0.08])


def _same(*args, **kw) -> np.ndarray:
    ours, ref = align_depth_to_color(*args, **kw), reference_align(*args, **kw)
    assert ours.dtype == ref.dtype == np.uint16 and ours.shape == ref.shape
    mismatch = np.flatnonzero(ours != ref)
    assert mismatch.size == 0, f"{mismatch.size} pixels differ, first at flat index {mismatch[:5]}"
    return ours


@pytest.fixture(scope="module")
def d435(real_d435_bag: Path) -> dict:
    """The recording's first frame through RealSenseFile (which registers with runtime.frames.align)."""
    pytest.importorskip("pyrealsense2", reason="needs the [realsense] extra")
    from runtime.sources.realsense_file import RealSenseFile

    with RealSenseFile(real_d435_bag) as src:
        f = src.read()
        depth_m, K_d, T = f.extras["depth_unaligned"]
        return {"raw": depth_m_to_raw(depth_m, src.depth_scale_m), "K_d": K_d, "K": src.K, "size": src.color_size,
                "T": T, "scale": src.depth_scale_m, "frame_raw": f.extras["depth_raw"]}


def test_real_d435_frame_is_registered_exactly_as_before(d435: dict) -> None:
    a = d435
    ref = reference_align(a["raw"], a["K_d"], a["K"], a["size"], a["T"], a["scale"])
    assert np.array_equal(a["frame_raw"], ref)  # what the source hands out
    assert 0.9 < (ref > 0).mean() < 1.0  # a real frame: mostly covered, with holes
    _same(a["raw"], a["K_d"], a["K"], a["size"], a["T"], a["scale"])


@pytest.mark.parametrize("colour", ["distorted", "half_size", "double_size"])
def test_real_d435_depth_into_other_colour_cameras(d435: dict, colour: str) -> None:
    """Brown-Conrady colour, a colour camera coarser than depth (many depth pixels per colour pixel: the z-buffer
    decides) and one finer (3-4 pixel splats)."""
    a = d435
    K, (w, h), coeffs = a["K"].copy(), a["size"], None
    if colour == "distorted":
        coeffs = BROWN_CONRADY
    else:
        s = 0.5 if colour == "half_size" else 2.0
        K[:2] *= s
        w, h = int(w * s), int(h * s)
    out = _same(a["raw"], a["K_d"], K, (w, h), a["T"], a["scale"], coeffs)
    assert (out > 0).mean() > 0.5


def test_bag_with_unaligned_depth_is_registered_exactly_as_before(tmp_path: Path) -> None:
    """The bag fixture shares intrinsics between depth and colour and offsets them along x only, so every y corner
    lands exactly on a pixel boundary: the rounding has to follow the old arithmetic step for step."""
    pytest.importorskip("pybullet", reason="the fixture is rendered by the sim ([sim] extra)")
    from runtime.sources.open import open_recording
    from sim.source import SimFrameSource
    from tests import bag_fixtures as bf

    src = SimFrameSource("static", width=640, height=480, num_frames=14)
    frames = bf.shifted([src.read() for _ in range(2)])
    T_colour_depth = np.linalg.inv(bf.T_LINK_COLOUR @ bf.T_FRAME_OPTICAL) @ bf.T_FRAME_OPTICAL
    stored = []
    for f in frames:  # what write_bag stores as the depth camera's image: colour depth registered the other way
        stored.append(_same(depth_m_to_raw(f.depth_m, 0.001), f.K, f.K, (640, 480), np.linalg.inv(T_colour_depth),
                            0.001))
    path = bf.write_bag(tmp_path / "unaligned", frames, src.T_base_cam, "unaligned")
    with open_recording(path) as source:
        read = list(source)
    assert len(read) == 2
    for f, raw in zip(read, stored, strict=True):
        ref = reference_align(raw, f.K, f.K, (640, 480), T_colour_depth, 0.001)
        assert np.array_equal(depth_m_to_raw(f.depth_m, 0.001), ref)
        assert (ref > 0).mean() > 0.9


def _K(f: float, w: int, h: int) -> np.ndarray:
    return np.array([[f, 0, w / 2 - 0.5], [0, f, h / 2 - 0.5], [0, 0, 1.0]])


def _T(yaw_rad: float, t_m: tuple[float, float, float]) -> np.ndarray:
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    T = np.eye(4)
    T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    T[:3, 3] = t_m
    return T


def test_occlusions_and_random_depth_keep_the_nearest() -> None:
    """Random depth (every neighbour at another range) seen from a camera 5 cm aside and turned: the splats overlap
    everywhere, so the nearest-wins rule decides most pixels. Also the identity case (every corner on a boundary)."""
    rng = np.random.default_rng(3)
    raw = rng.integers(0, 6000, (120, 160)).astype(np.uint16)
    raw[raw < 300] = 0
    out = _same(raw, _K(140.0, 160, 120), _K(180.0, 160, 120), (160, 120), _T(0.05, (0.05, 0.01, 0.0)), 0.001)
    assert (out > 0).any()
    ident = _same(raw, _K(140.0, 160, 120), _K(140.0, 160, 120), (160, 120), np.eye(4), 0.001)
    assert np.count_nonzero(ident) > 0
    fine = _same(raw, _K(140.0, 160, 120), _K(840.0, 960, 720), (960, 720), _T(0.0, (0.03, 0.0, 0.0)), 0.001)
    assert (fine > 0).mean() > 0.5  # 6-7 pixel splats, wider than the offsets the splat precomputes


def test_edge_cases_match() -> None:
    K, T = _K(100.0, 64, 48), _T(0.0, (0.02, 0.0, 0.0))
    empty = np.zeros((48, 64), np.uint16)
    assert not _same(empty, K, K, (64, 48), T, 0.001).any()
    one = empty.copy()
    one[20, 30] = 1500  # the only valid pixel: the old code's matmul had one row
    assert _same(one, K, K, (64, 48), T, 0.001).any()
    two = one.copy()
    two[47, 63] = 900  # the last band then holds a single valid pixel among many
    _same(two, K, K, (64, 48), T, 0.001)
    far = np.full((48, 64), 65535, np.uint16)  # the largest raw value survives the z-buffer's offset
    assert (_same(far, K, K, (64, 48), T, 0.001) == 65535).sum() > 1000
    column = np.full((7, 1), 1200, np.uint16)  # one pixel wide, an odd number of rows
    _same(column, _K(5.0, 1, 7), _K(5.0, 1, 7), (1, 7), T, 0.001)
    only = _same(np.full((1, 1), 800, np.uint16), _K(2.0, 1, 1), _K(2.0, 3, 3), (3, 3), np.eye(4), 0.001)
    assert (only == 800).sum() == 4  # one depth pixel covering 2x2 colour pixels
    row = np.full((1, 9), 700, np.uint16)  # one row: the band, and a window of it, is a single row
    row[0, :4] = 0
    _same(row, _K(5.0, 9, 1), _K(5.0, 9, 1), (9, 1), T, 0.001)
    behind = np.full((48, 64), 30, np.uint16)  # 3 cm: some points fall behind a colour camera 10 cm ahead
    _same(behind, K, K, (64, 48), _T(0.4, (0.0, 0.0, -0.1)), 0.001, BROWN_CONRADY)
    wide = _K(40.0, 64, 48)  # a 77 deg lens turned 42 deg: near points behind the colour camera project (mirrored)
    scattered = np.random.default_rng(111).integers(20, 4000, (48, 64)).astype(np.uint16)
    assert _same(scattered, wide, wide, (64, 48), _T(0.741, (-0.184, 0.0, -0.077)), 0.001).any()
