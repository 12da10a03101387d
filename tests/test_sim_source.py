"""`SimFrameSource` honours the `FrameSource` contract and can be driven by an external base pose."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet", reason="needs the [sim] extra")

from runtime.errors import ConfigError, EndOfStream
from runtime.frames import Frame
from runtime.geometry.transforms import T_from_xy_yaw as T_world_base_from_pose
from runtime.sources import FrameSource
from sim.source import SimFrameSource
from sim.world import SimWorld


def test_scenario_frames_carry_everything_and_end_with_end_of_stream() -> None:
    src = SimFrameSource("static", seed=1, width=160, height=120, num_frames=16)
    assert isinstance(src, FrameSource) and len(src) == 16
    frames = []
    with src:
        for _ in range(16):
            frames.append(src.read(timeout_s=0.5))
        with pytest.raises(EndOfStream, match="all 16 frames"):
            src.read()
        with pytest.raises(EndOfStream):
            src.read()
    assert [f.index for f in frames] == list(range(16))
    stamps = np.array([f.stamp_s for f in frames])
    np.testing.assert_allclose(np.diff(stamps), 1.0 / src.fps)
    assert stamps[0] == 0.0
    for f in frames:
        assert isinstance(f, Frame)
        assert f.rgb.shape == (120, 160, 3) and f.rgb.dtype == np.uint8
        assert f.depth_m.shape == (120, 160) and f.depth_m.dtype == np.float32
        assert f.instance_mask.shape == (120, 160)
        assert f.depth_scale_m == 0.001
        np.testing.assert_allclose(f.K, src.K)
        assert f.valid_depth_fraction > 0.9
        T_wb = f.T_world_base
        np.testing.assert_allclose(T_wb, T_world_base_from_pose(*f.extras["base_pose"]))
        np.testing.assert_allclose(f.T_world_cam, T_wb @ f.extras["T_base_cam"])
        assert f.T_world_cam[2, 3] == pytest.approx(1.25)
        assert f.source == "sim:static"
    for a, b in zip(frames, frames[1:]):
        assert not np.array_equal(a.rgb, b.rgb), f"frame {b.index} repeats frame {a.index}: the camera must move"
    with pytest.raises(EndOfStream, match="closed"):
        src.read()


def test_iteration_yields_each_frame_once() -> None:
    with SimFrameSource("dynamic", seed=0, width=64, height=48, num_frames=30) as src:
        indices = [f.index for f in src]
    assert indices == list(range(30))


def test_pose_provider_drives_the_camera() -> None:
    world = SimWorld(seed=2, width=160, height=120)
    y = world.layout.door_y_m
    wanted = [(2.0, y, np.pi), (1.5, y, np.pi), (1.0, y, np.pi - 0.2)]
    poses = iter(wanted)
    clock = iter([10.0, 10.1, 10.25])
    src = SimFrameSource.from_pose_provider(world, lambda: next(poses), clock_fn=lambda: next(clock), num_frames=3)
    with src:
        frames = list(src)
    assert [f.extras["base_pose"] for f in frames] == wanted
    assert [f.stamp_s for f in frames] == [10.0, 10.1, 10.25]
    for f in frames:
        np.testing.assert_allclose(f.T_world_cam, T_world_base_from_pose(*f.extras["base_pose"]) @ world.T_base_cam)
    # 0.5 m closer to the wall at x = 0: the centre ray (pitched 0.25 rad down) is 0.5 / cos(0.25) m shorter in z
    c = frames[0].depth_m[60, 80] - frames[1].depth_m[60, 80]
    assert c == pytest.approx(0.5 / np.cos(0.25), abs=0.01)
    # the source does not own the world: it still renders after the source is closed
    assert world.render()[0].shape == (120, 160, 3)
    endless = SimFrameSource.from_pose_provider(world, lambda: (1.0, y, 0.0), fps=15.0)
    stamps = [endless.read().stamp_s for _ in range(3)]
    np.testing.assert_allclose(stamps, [0.0, 1 / 15, 2 / 15])
    with pytest.raises(TypeError, match="no length"):
        len(endless)
    bad = SimFrameSource.from_pose_provider(world, lambda: (1.0, float("nan"), 0.0))
    with pytest.raises(ConfigError, match="finite"):
        bad.read()
    with pytest.raises(ConfigError, match="fps"):
        SimFrameSource.from_pose_provider(world, lambda: (1.0, y, 0.0), fps=0.0)
    world.close()


def test_unknown_scenario_is_a_clear_error() -> None:
    with pytest.raises(ConfigError, match="choose one of"):
        SimFrameSource("maze", width=64, height=48)


def test_pose_provider_with_an_odometry_origin_starts_at_the_world_start_pose() -> None:
    with SimWorld(seed=0, width=64, height=48) as world:
        x0, y0, yaw0 = world.start_pose
        assert not world.collides(x0, y0, 0.3)
        origin = (x0, y0, 0.5)
        odom = iter([(0.0, 0.0, 0.0), (1.0, 0.0, 0.25)])
        src = SimFrameSource.from_pose_provider(world, lambda: next(odom), origin_pose=origin, num_frames=2)
        first, second = list(src)
    assert first.extras["base_pose"] == pytest.approx(origin)
    assert first.extras["odom_pose"] == (0.0, 0.0, 0.0)
    # one metre forward in odometry is one metre along the origin's heading in the world
    assert second.extras["base_pose"] == pytest.approx((x0 + np.cos(0.5), y0 + np.sin(0.5), 0.75))
