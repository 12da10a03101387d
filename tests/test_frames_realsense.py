"""RealSense sources on real pyrealsense2: the shared D435 .bag, a .db3 synthesised here, bad files, no camera."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pyrealsense2 as rs
import pytest

pytest.importorskip("pyrealsense2", reason="needs the [realsense] extra")

from runtime.errors import FrameError, RecordingError
from runtime.frames.align import align_depth_to_color
from runtime.sources.realsense_camera import NoCameraError, RealSenseCamera
from runtime.sources.realsense_file import RealSenseFile

W, H, N = 64, 48, 12


def _synth_db3(path: Path) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """A recording made with rs.software_device + rs.recorder (io-ecosystem §1.3); depth registered to colour."""
    sd = rs.software_device()
    ds, cs = sd.add_sensor("Stereo Module"), sd.add_sensor("RGB Camera")
    intr = rs.intrinsics()
    intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = W, H, 50.0, 50.0, W / 2, H / 2
    intr.model, intr.coeffs = rs.distortion.none, [0.0] * 5
    streams = []
    for stype, uid, bpp, fmt in ((rs.stream.depth, 0, 2, rs.format.z16), (rs.stream.color, 1, 3, rs.format.rgb8)):
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid, vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = stype, 0, uid, W, H, 30, bpp, fmt
        vs.intrinsics = intr
        streams.append(vs)
    dp, cp = ds.add_video_stream(streams[0]), cs.add_video_stream(streams[1])
    ds.add_read_only_option(rs.option.depth_units, 0.001)
    ex = rs.extrinsics()
    ex.rotation, ex.translation = [1, 0, 0, 0, 1, 0, 0, 0, 1], [0.0, 0.0, 0.0]
    dp.register_extrinsics_to(cp, ex)
    sd.create_matcher(rs.matchers.default)
    recorder = rs.recorder(str(path), sd)
    ds.open(dp)
    cs.open(cp)
    q = rs.frame_queue(4 * N)
    ds.start(q)
    cs.start(q)
    rng = np.random.default_rng(7)
    depths = [rng.integers(300, 9000, (H, W)).astype(np.uint16) for _ in range(N)]
    colors = [rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(N)]
    for i in range(N):
        for sensor, prof, arr, bpp in ((ds, dp, depths[i], 2), (cs, cp, colors[i], 3)):
            f = rs.software_video_frame()  # a fresh one per frame (reuse corrupts the heap)
            f.pixels, f.stride, f.bpp = arr, W * bpp, bpp
            f.timestamp, f.domain, f.frame_number = i * 1000.0 / 30, rs.timestamp_domain.hardware_clock, i
            f.profile = prof.as_video_stream_profile()
            if bpp == 2:
                f.depth_units = 0.001
            sensor.on_video_frame(f)
    time.sleep(0.2)
    for s in (ds, cs):
        s.stop()
        s.close()
    recorder.pause()
    del recorder
    return depths, colors


def test_real_d435_bag_reads_colour_with_aligned_depth(real_d435_bag: Path) -> None:
    with RealSenseFile(real_d435_bag) as src:
        frames = list(src)
    assert len(frames) >= 1
    f = frames[0]
    assert f.rgb.shape == (480, 640, 3) and f.depth_m.shape == (480, 640)
    assert f.depth_scale_m == pytest.approx(0.001, rel=1e-6)  # read from the file (0.0010000000474974513)
    # the colour intrinsics stored in the file (io-ecosystem §1.2, read with rs_inspect)
    assert f.K[0, 0] == pytest.approx(613.20, abs=0.01) and f.K[1, 1] == pytest.approx(613.42, abs=0.01)
    assert f.K[0, 2] == pytest.approx(319.94, abs=0.01) and f.K[1, 2] == pytest.approx(239.18, abs=0.01)
    assert 0.9 < f.valid_depth_fraction <= 1.0
    assert 1.3 < float(np.median(f.depth_m[f.depth_m > 0])) < 1.8  # median about 1.54 m
    assert src.depth_K[0, 0] == pytest.approx(390.43, abs=0.01)


def test_numpy_alignment_matches_librealsense_align(real_d435_bag: Path) -> None:
    """Our align against rs.align on the same frameset (the pipeline is used only as the reference here)."""
    pipe, cfg = rs.pipeline(), rs.config()
    cfg.enable_device_from_file(str(real_d435_bag), repeat_playback=False)
    profile = pipe.start(cfg)
    profile.get_device().as_playback().set_real_time(False)
    try:
        ok, fs = pipe.try_wait_for_frames(5000)
        assert ok
        depth = fs.get_depth_frame()
        raw = np.asanyarray(depth.get_data()).copy()
        dprof = depth.profile.as_video_stream_profile()
        cprof = fs.get_color_frame().profile.as_video_stream_profile()
        reference = np.asanyarray(rs.align(rs.stream.color).process(fs).get_depth_frame().get_data()).copy()
        scale = profile.get_device().first_depth_sensor().get_depth_scale()
        di, ci, ex = dprof.get_intrinsics(), cprof.get_intrinsics(), dprof.get_extrinsics_to(cprof)
    finally:
        pipe.stop()
    T = np.eye(4)
    T[:3, :3] = np.asarray(ex.rotation).reshape(3, 3).T
    T[:3, 3] = ex.translation
    K = lambda i: np.array([[i.fx, 0, i.ppx], [0, i.fy, i.ppy], [0, 0, 1.0]])  # noqa: E731
    ours = align_depth_to_color(raw, K(di), K(ci), (ci.width, ci.height), T, scale)
    both = (ours > 0) & (reference > 0)
    assert (ours > 0).mean() == pytest.approx((reference > 0).mean(), abs=0.01)
    assert both.mean() > 0.9
    assert np.mean(ours[both] == reference[both]) > 0.99


def test_synthesised_db3_reads_every_frame_once_bit_exact(tmp_path: Path) -> None:
    path = tmp_path / "synth.db3"
    depths, colors = _synth_db3(path)
    with RealSenseFile(path, end_grace_s=0.5) as src:
        frames = list(src)
    assert [f.extras["color_frame_number"] for f in frames] == list(range(N))
    assert [f.extras["depth_frame_number"] for f in frames] == list(range(N))
    for f, d, c in zip(frames, depths, colors):
        assert np.array_equal(f.rgb, c)
        assert np.array_equal(f.extras["depth_raw"], d)
        assert np.array_equal(f.depth_m, (d / 1000.0).astype(np.float32))
    assert frames[0].depth_scale_m == pytest.approx(0.001, rel=1e-6)
    assert frames[0].K[0, 0] == 50.0


def test_a_bag_that_is_not_a_realsense_recording(tmp_path: Path) -> None:
    bogus = tmp_path / "holiday.bag"
    bogus.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 8)
    with pytest.raises(RecordingError, match=r"holiday\.bag: not a RealSense recording"):
        RealSenseFile(bogus)


def test_all_zero_depth_frame_is_named(tmp_path: Path) -> None:
    path = tmp_path / "synth.db3"
    _synth_db3(path)
    with RealSenseFile(path, min_valid_depth=1.01, end_grace_s=0.5) as src:  # nothing passes a 101% bar
        with pytest.raises(FrameError, match=r"synth\.db3: frame 0 .* valid depth"):
            src.read()
        with pytest.raises(FrameError, match=r"frame 1 "):
            src.read()  # the reader moved on


def test_no_camera_gives_a_clear_error() -> None:
    assert len(rs.context().query_devices()) == 0  # this machine has no RealSense attached
    with pytest.raises(NoCameraError, match="no RealSense camera found"):
        RealSenseCamera()
