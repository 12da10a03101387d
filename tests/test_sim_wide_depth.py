"""The sim renders the D435's depth stream before its alignment to colour (79 degrees wide against the colour's 55),
attached as a RealSense source attaches it, and the safety layers see with it what the colour view does not show."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("pybullet", reason="needs the [sim] extra")

from runtime.config.robot import load_robot_config  # noqa: E402
from runtime.loop.drive import Driver  # noqa: E402
from runtime.policy.actions import MOVE_STEP_M, TURN_STEP_RAD  # noqa: E402
from runtime.safety.gate import UNALIGNED_DEPTH, ObstacleGate, depth_points_base  # noqa: E402
from runtime.safety.local_map import LocalObstacleMap  # noqa: E402
from sim.plugin import MonitorView  # noqa: E402
from sim.source import SimFrameSource  # noqa: E402
from sim.world import SimWorld  # noqa: E402

W, H = 160, 120
BESIDE_DEG = 37.0  # beyond the colour view's 28 degrees to the left, inside the depth stream's 40


@pytest.fixture
def world():
    """Seed 0's rooms with their objects taken out, and a 1 m post 1.6 m from the start pose, 37 degrees left."""
    with SimWorld(seed=0, width=W, height=H) as w:
        for obj in w.objects:
            w.remove_object(obj.id)
        x, y, yaw = w.start_pose
        a = yaw + math.radians(BESIDE_DEG)
        w.post = w.add_box((x + 1.6 * math.cos(a), y + 1.6 * math.sin(a)), size_m=(0.15, 0.15, 1.0), name="post")
        yield w


def _frame(world: SimWorld, wide: bool):
    return SimFrameSource.from_pose_provider(world, lambda: world.start_pose, wide_depth=wide).read()


def _bearings_deg(points: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan2(points[:, 1], points[:, 0]))


def test_the_depth_stream_is_rendered_only_when_asked_and_spans_its_own_width(world: SimWorld) -> None:
    assert UNALIGNED_DEPTH not in _frame(world, wide=False).extras  # no second render unless the safety layers run
    frame = _frame(world, wide=True)
    depth_m, K_depth, T_color_depth = frame.extras[UNALIGNED_DEPTH]
    assert depth_m.shape == (H, W) and depth_m.dtype == np.float32
    assert K_depth[0, 0] == pytest.approx(390.43 * W / 640)  # the recording's depth fx, at this size
    assert T_color_depth[0, 3] == pytest.approx(0.0143, abs=1e-4)
    narrow = depth_points_base(replace(frame, extras={}), world.T_base_cam)
    wide = depth_points_base(frame, world.T_base_cam)
    colour_half = math.degrees(math.atan(W / 2 / frame.K[0, 0]))  # 27.5 (30.6 in the floor's corners: the pitch)
    assert np.abs(_bearings_deg(narrow)).max() < colour_half + 3.5
    assert _bearings_deg(wide).max() > colour_half + 12 and _bearings_deg(wide).min() < -(colour_half + 12)
    # where both see, they agree (the gate deprojects the second image with its own K and mount): the dividing wall
    # beside the doorway, 4 m ahead, and the floor 2 m ahead
    wall = [p[(np.abs(_bearings_deg(p) - 15) < 3) & (p[:, 2] > 0.5) & (p[:, 2] < 1.5)] for p in (wide, narrow)]
    assert len(wall[0]) > 20 and len(wall[1]) > 20
    assert np.median(wall[0][:, 0]) == pytest.approx(np.median(wall[1][:, 0]), abs=0.02)
    floor = [p[(p[:, 0] > 2.0) & (p[:, 0] < 2.5) & (np.abs(p[:, 1]) < 0.3)] for p in (wide, narrow)]
    assert abs(np.median(floor[0][:, 2])) < 0.01 and abs(np.median(floor[1][:, 2])) < 0.01


def test_the_monitors_view_carries_the_depth_stream_at_its_size(world: SimWorld) -> None:
    frame = MonitorView(world, lambda: (0.0, 0.0, 0.0), world.start_pose, wide_depth=True).read()
    depth_m, K_depth, _ = frame.extras[UNALIGNED_DEPTH]
    assert depth_m.shape == (120, 160) and K_depth[0, 0] == pytest.approx(390.43 / 4)
    post = depth_points_base(frame, world.T_base_cam)
    near = post[(np.abs(_bearings_deg(post) - BESIDE_DEG) < 3) & (post[:, 2] > 0.1)]
    assert len(near) >= 20 and np.median(np.hypot(near[:, 0], near[:, 1])) == pytest.approx(1.6 - 0.075, abs=0.1)
    assert not (frame.instance_mask == world.post).any()  # the colour view does not show it


def test_the_gate_shortens_a_drive_toward_a_post_only_the_depth_stream_shows(world: SimWorld) -> None:
    robot = load_robot_config("sim")
    allowed = {}
    for wide in (False, True):
        frame = _frame(world, wide)
        assert not (frame.instance_mask == world.post).any()
        gate = ObstacleGate(world.T_base_cam, robot.body, robot.safety, MOVE_STEP_M, TURN_STEP_RAD)
        turn, forward, reasons = Driver(gate, None, None, lambda: None, lambda t: None).plan(
            math.radians(30), 1.5, frame)
        assert turn == pytest.approx(math.radians(30))  # the post is outside the turn's swept circle
        allowed[wide] = forward, reasons
    assert allowed[False] == (1.5, [])  # colour-aligned depth only: the drive would run into the post
    forward, reasons = allowed[True]
    assert forward == pytest.approx(0.75) and "after the +30 deg turn" in reasons[0]  # 1.2 m to the post - 0.25


def _near_post(local: LocalObstacleMap, xy: tuple[float, float]) -> int:
    """Kept voxels where the post stood, above 0.2 m (lower ones have the floor too near behind them to be seen
    through: they go after `keep_s`, wide view or not)."""
    pts = local.points_world()
    return int(((np.hypot(pts[:, 0] - xy[0], pts[:, 1] - xy[1]) < 0.25) & (pts[:, 2] > 0.2)).sum())


def test_the_local_map_clears_what_only_the_depth_stream_sees_through(world: SimWorld) -> None:
    robot = load_robot_config("sim")
    xy = world.object(world.post).xy
    local = LocalObstacleMap(world.T_base_cam, robot.body, robot.safety)
    local.add(_frame(world, wide=True))
    assert _near_post(local, xy) >= 3  # the post, beside the colour view
    world.remove_object(world.post)
    narrow = _frame(world, wide=True)
    local.add(replace(narrow, extras={}))  # the colour view does not show where it stood: kept
    assert _near_post(local, xy) >= 3
    local.add(_frame(world, wide=True))  # the depth stream sees the wall behind it: cleared at once
    assert _near_post(local, xy) == 0


@pytest.mark.parametrize("dry_run", [False, True])
def test_the_closed_loop_renders_the_depth_stream_only_when_a_base_moves(dry_run: bool) -> None:
    import contextlib

    from runtime.sources.registry import SourceOptions
    from sim.plugin import plugin

    robot = load_robot_config("sim")
    with contextlib.ExitStack() as stack:
        rig = plugin.open_closed_loop(SourceOptions(seed=0, width=W, height=H), robot.base.base_limits(), dry_run,
                                      stack)
        frames = [rig.source.read(), rig.monitor_source.read()]
    assert all((UNALIGNED_DEPTH in f.extras) is (not dry_run) for f in frames)


def test_the_monitor_stops_for_a_post_beside_the_bumper_only_the_depth_stream_shows() -> None:
    """A 4 cm post 0.19 m past the bumper at the corridor's edge (31 degrees off the axis): in the stop zone of a
    forward, outside the colour view all the way."""
    import contextlib

    from runtime.safety.collision_monitor import CollisionMonitor
    from runtime.sources.registry import SourceOptions
    from sim.plugin import plugin

    robot = load_robot_config("sim")
    limits = robot.base.base_limits()
    stopped = {}
    for wide in (True, False):
        with contextlib.ExitStack() as stack:
            rig = plugin.open_closed_loop(SourceOptions(seed=0, width=W, height=H), limits, False, stack)
            world = rig.source.world
            for obj in world.objects:
                world.remove_object(obj.id)
            x, y, yaw = world.start_pose
            world.add_box((x + 0.5, y + 0.32), size_m=(0.04, 0.04, 1.0), name="post")
            view = rig.monitor_source if wide else MonitorView(world, rig.monitor_source.pose_fn, world.start_pose)
            monitor = CollisionMonitor(view, rig.base, rig.T_base_cam, robot.body, robot.safety,
                                       limits.max_linear_mps, capture_time=lambda f: f.stamp_s)
            result, interventions = monitor.run("forward", 0.5, lambda base=rig.base: base.forward(0.5))
            stopped[wide] = [i for i in interventions if i["kind"] == "stop_zone"], result
    assert stopped[True][0] and stopped[True][0][0]["source"] == "depth" and not stopped[True][1].ok
    assert stopped[True][1].achieved < 0.1  # stopped at once: the post was in the stop zone from the start
    assert not stopped[False][0] and stopped[False][1].ok  # the colour view never showed it
