"""Scripted scenarios: the static walk covers both rooms; the dynamic one really removes and moves objects."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("pybullet", reason="needs the [sim] extra")

from runtime.errors import ConfigError
from sim.camera import deproject
from sim.scenarios import STEP_M, STEP_RAD, build_scenario
from sim.source import SimFrameSource
from sim.world import SimWorld


@pytest.fixture(scope="module")
def world() -> SimWorld:
    w = SimWorld(seed=0, width=160, height=120)
    yield w
    w.close()


def _steps(poses) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(poses)
    d = np.hypot(*np.diff(p[:, :2], axis=0).T)
    turn = np.abs(np.remainder(np.diff(p[:, 2]) + math.pi, 2 * math.pi) - math.pi)
    return d, turn


def test_static_walk_visits_both_rooms_without_hitting_anything(world: SimWorld) -> None:
    sc = build_scenario("static", world)
    assert len(sc) >= 30 and not sc.edits
    rooms = [world.room_at(x, y) for x, y, _ in sc.poses]
    assert rooms[0] == "room_a" and rooms[-1] == "room_b" and set(rooms) == {"room_a", "room_b"}
    d, turn = _steps(sc.poses)
    assert d.max() <= STEP_M + 1e-9 and turn.max() <= STEP_RAD + 1e-9
    assert np.all((d > 1e-6) | (turn > 1e-6)), "every frame moves the camera"
    # a full look-around in room A: the yaw sweeps the whole circle there
    yaw_a = np.array([yaw for (x, y, yaw), r in zip(sc.poses, rooms) if r == "room_a"])
    hist, _ = np.histogram(yaw_a, bins=8, range=(-math.pi, math.pi))
    assert np.all(hist > 0)
    assert not any(world.collides(x, y, 0.3) for x, y, _ in sc.poses)
    # the rate keeps the base under 0.5 m/s and 0.8 rad/s
    assert d.max() * sc.rate_hz <= 0.5 + 1e-6 and turn.max() * sc.rate_hz <= 0.8 + 1e-6


def test_num_frames_resamples_and_keeps_keyframes(world: SimWorld) -> None:
    full = build_scenario("dynamic", world)
    short = build_scenario("dynamic", world, num_frames=40)
    assert len(short) == 40
    assert set(short.marks) == set(full.marks)
    for name, step in short.marks.items():
        assert short.poses[step] == pytest.approx(full.poses[full.marks[name]])
    assert short.edits[0].step == short.marks["away"]
    with pytest.raises(ConfigError, match="num_frames >= "):
        build_scenario("dynamic", world, num_frames=5)
    with pytest.raises(ConfigError, match="unknown sim scenario 'corridor'"):
        build_scenario("corridor", world)


def _pixels_near(frame, object_id: int, xy: tuple[float, float], radius_m: float) -> int:
    vs, us = np.nonzero((frame.instance_mask == object_id) & (frame.depth_m > 0))
    if len(vs) == 0:
        return 0
    pts = deproject(frame.K, frame.T_world_cam, us, vs, frame.depth_m[vs, us])
    return int(np.sum(np.hypot(pts[:, 0] - xy[0], pts[:, 1] - xy[1]) < radius_m))


@pytest.mark.parametrize("seed", [0, 3])
def test_dynamic_scenario_removes_and_moves_objects_while_the_robot_is_away(seed: int) -> None:
    with SimFrameSource("dynamic", seed=seed, width=160, height=120, num_frames=40) as src:
        sc, world = src.scenario, src.world
        info, marks = sc.info, sc.marks
        removed, moved = info["removed_id"], info["moved_id"]
        sizes = {o.id: max(o.size[:2]) for o in world.objects}
        frames = list(src)
    assert len(frames) == 40
    edit_steps = {e.step for e in sc.edits}
    assert edit_steps == {marks["away"]}
    assert {e.action for e in sc.edits} == {"remove", "move"}
    away = frames[marks["away"]]
    assert away.extras["edits"] and all(not f.extras["edits"] for f in frames if f.index != marks["away"])
    x, y, _ = away.extras["base_pose"]
    assert world.room_at(x, y) == "room_b", "edits happen while the robot is in the other room"
    assert not (away.instance_mask == removed).any() and not (away.instance_mask == moved).any()

    r_xy, m_from, m_to = info["removed_xy"], info["moved_from_xy"], info["moved_to_xy"]
    assert math.dist(m_from, m_to) > 1.0
    before, after = frames[marks["look_removed_before"]], frames[marks["look_removed_after"]]
    assert before.extras["base_pose"] == pytest.approx(after.extras["base_pose"])
    assert _pixels_near(before, removed, r_xy, sizes[removed]) > 50
    assert all(not (f.instance_mask == removed).any() for f in frames[marks["away"] :]), "removed means gone"

    before, after = frames[marks["look_moved_before"]], frames[marks["look_moved_after"]]
    assert before.extras["base_pose"] == pytest.approx(after.extras["base_pose"])
    assert _pixels_near(before, moved, m_from, sizes[moved]) > 50
    assert _pixels_near(after, moved, m_from, sizes[moved]) == 0
    new_look = frames[marks["look_moved_to_after"]]
    assert _pixels_near(new_look, moved, m_to, sizes[moved]) > 50
    assert _pixels_near(new_look, moved, m_from, sizes[moved]) == 0


def test_pose_at_interpolates_between_frames_and_refuses_outside(world: SimWorld) -> None:
    sc = build_scenario("static", world, num_frames=20)
    stamps = sc.stamps_s
    assert len(stamps) == 20 and stamps[0] == 0.0
    for i in (0, 7, 19):
        assert sc.pose_at(stamps[i]) == pytest.approx(sc.poses[i])
    mid = sc.pose_at((stamps[3] + stamps[4]) / 2)
    assert mid[:2] == pytest.approx(tuple((np.asarray(sc.poses[3][:2]) + sc.poses[4][:2]) / 2))
    with pytest.raises(ConfigError, match="outside its poses"):
        sc.pose_at(stamps[-1] + 0.5)
    with pytest.raises(ConfigError, match="outside its poses"):
        sc.pose_at(-0.1)
