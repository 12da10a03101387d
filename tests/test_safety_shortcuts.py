"""The gate's faster paths decide as the ones they replaced: the local map's merge (was a lexsort of the
concatenation) and the observed floor taken from the gate's own deprojection (was a second one at twice the stride)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from runtime.config.robot import load_robot_config
from runtime.safety.gate import (
    TURN_SAMPLE_RAD,
    ObstacleGate,
    coarser_points,
    depth_points_base,
    depth_points_grid,
    shortened_turn,
)
from runtime.safety.local_map import _merge
from runtime.safety.observed import ObservedFloor, _pack
from runtime.sources import open_recording

FIXTURE = Path(__file__).parent / "data" / "static"


def _lexsort_merge(keys, seen, new, stamp):
    """The map's former merge: concatenate, sort by key then latest sighting first, keep the first of each key."""
    keys = np.concatenate([keys, new])
    seen = np.concatenate([seen, np.full(new.size, stamp)])
    order = np.lexsort((-seen, keys))
    keys, seen = keys[order], seen[order]
    first = np.ones(keys.size, bool)
    first[1:] = keys[1:] != keys[:-1]
    return keys[first], seen[first]


def test_merge_keeps_each_voxels_latest_sighting_as_the_sort_did() -> None:
    rng = np.random.default_rng(0)
    for trial in range(200):
        keys = np.unique(rng.integers(-50, 50, rng.integers(0, 60)))
        seen = rng.uniform(0, 10, keys.size)
        new = np.unique(rng.integers(-50, 50, rng.integers(0, 60)))
        stamp = float(rng.uniform(0, 12))  # older than some kept sightings too (a monitor frame placed late)
        got_k, got_s = _merge(keys, seen, new, stamp)
        want_k, want_s = _lexsort_merge(keys, seen, new, stamp)
        np.testing.assert_array_equal(got_k, want_k, err_msg=f"trial {trial}")
        np.testing.assert_array_equal(got_s, want_s, err_msg=f"trial {trial}")
    assert _merge(np.zeros(0, np.int64), np.zeros(0), np.array([3, 5]), 1.0)[0].tolist() == [3, 5]


def test_observed_floor_from_the_gates_deprojection_has_the_same_cells() -> None:
    robot = load_robot_config("sim")
    gate = ObstacleGate(robot.extrinsic.T_base_cam())
    stride = gate.config.pixel_stride
    own, shared = ObservedFloor(gate), ObservedFloor(gate)
    with open_recording(FIXTURE) as source:
        frames = [f for _, f in zip(range(12), source, strict=False)]
    for frame in frames:
        grid = depth_points_grid(frame, gate.T_base_cam, stride)
        np.testing.assert_array_equal(grid[0], depth_points_base(frame, gate.T_base_cam, stride))
        coarse = coarser_points(*grid, 2)
        np.testing.assert_allclose(coarse, depth_points_base(frame, gate.T_base_cam, 2 * stride), atol=1e-9)
        own.add(frame)
        shared.add(frame, grid)
        np.testing.assert_array_equal(own._keys, shared._keys)
    assert len(own) > 100


def test_observed_cells_merge_as_a_union_of_sorted_sets() -> None:
    robot = load_robot_config("sim")
    floor = ObservedFloor(ObstacleGate(robot.extrinsic.T_base_cam()), cell_m=0.1, radius_m=50.0)
    rng = np.random.default_rng(1)
    want = np.zeros(0, np.int64)
    for _ in range(20):
        xy = rng.uniform(-3, 3, (rng.integers(0, 300), 2))
        before = floor._keys.copy()
        floor._merge(xy, np.zeros(2))
        want = np.union1d(before, _pack(np.floor(xy / 0.1)))
        np.testing.assert_array_equal(floor._keys, want)
    assert want.size > 100


def _random_pose(rng: np.random.Generator) -> np.ndarray:
    """A base pose in a world whose axes point anywhere (a recording's world need not be z-up)."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    T = np.eye(4)
    T[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    T[:3, 3] = rng.uniform(-20, 20, 3)
    return T


def test_memory_points_beyond_every_check_are_left_out_without_changing_a_decision() -> None:
    from runtime.safety.config import SafetyConfig

    gate = ObstacleGate(np.eye(4), config=SafetyConfig(min_memory_points=3), step_m=0.25)
    rng = np.random.default_rng(2)
    changed_by_memory = 0
    for trial in range(60):
        T_world_base = _random_pose(rng)
        base_pts = np.concatenate([rng.uniform([-3, -3, -0.2], [4, 3, 1.6], (3000, 3)),
                                   rng.uniform([0.3, -0.5, 0.1], [2.0, 0.5, 1.0], (rng.integers(0, 8), 3))])
        world = (base_pts @ T_world_base[:3, :3].T + T_world_base[:3, 3]).astype(np.float32)
        forward = float(rng.choice([0.25, 0.75, 1.5, 3.0]))
        turn = float(rng.uniform(-np.pi, np.pi))
        full = gate.evidence(None, world, T_world_base)
        cut = gate.evidence(None, world, T_world_base, forward_m=forward)
        assert len(cut.memory) <= len(full.memory)
        for heading in (0.0, turn):
            a = gate.check_forward(forward, None, heading_rad=heading, evidence=full)
            b = gate.check_forward(forward, None, heading_rad=heading, evidence=cut)
            assert (a.allowed, a.nearest_obstacle_m, a.reason) == (b.allowed, b.nearest_obstacle_m, b.reason), trial
            changed_by_memory += a.shortened
        a, b = gate.check_turn(turn, None, evidence=full), gate.check_turn(turn, None, evidence=cut)
        assert (a.allowed, a.reason) == (b.allowed, b.reason), trial
    assert changed_by_memory > 10  # the memory points did decide some of these


def test_unobserved_by_binary_search_answers_as_isin_did() -> None:
    robot = load_robot_config("sim")
    floor = ObservedFloor(ObstacleGate(robot.extrinsic.T_base_cam()))
    rng = np.random.default_rng(1)
    for trial in range(50):
        floor._keys = np.unique(_pack(rng.integers(-40, 40, (int(rng.integers(0, 400)), 2))))
        xy = rng.uniform(-4.5, 4.5, (int(rng.integers(0, 300)), 2))
        want = ~np.isin(_pack(np.floor(xy / floor.cell_m)), floor._keys)
        np.testing.assert_array_equal(floor.unobserved(xy), want, err_msg=f"trial {trial}")


def _looped_blocked_at(gate: ObstacleGate, angle_rad: float, ev) -> float | None:
    """The turn check's former loop: one heading at a time, the first whose turned body holds enough evidence."""
    import math

    c, m = gate.config, gate.config.side_margin_m
    n = max(1, math.ceil(abs(angle_rad) / TURN_SAMPLE_RAD))
    for phi in np.linspace(0.0, angle_rad, n + 1)[1:]:
        co, si = math.cos(phi), math.sin(phi)
        counts = []
        for xy in (ev.depth, ev.memory, ev.lidar):
            rotated = np.stack([co * xy[:, 0] + si * xy[:, 1], -si * xy[:, 0] + co * xy[:, 1]], axis=1)
            counts.append(int(gate.footprint.inside(rotated, m).sum()))
        if counts[0] >= c.min_depth_points or counts[1] >= c.min_memory_points or counts[2] >= c.min_lidar_points:
            return float(phi)
    return None


@pytest.mark.parametrize("block", [1 << 18, 150])  # one pass for all headings, or a few headings per pass
def test_turn_check_of_all_headings_at_once_stops_where_the_loop_did(block, monkeypatch) -> None:
    import math

    from runtime.safety import gate as gate_module
    from runtime.safety.gate import Evidence

    monkeypatch.setattr(gate_module, "TURN_BLOCK", block)

    robot = load_robot_config("sim")
    gate = ObstacleGate(robot.extrinsic.T_base_cam(), robot.body, robot.safety, turn_step_rad=math.radians(15))
    f = gate.footprint
    r = math.hypot(max(f.front_m, f.rear_m) + 0.05, max(f.left_m, f.right_m) + 0.05)
    rng = np.random.default_rng(2)
    blocked = 0
    for trial in range(120):
        def ring(k: int):
            a, d = rng.uniform(-math.pi, math.pi, k), rng.uniform(0.6 * r, 1.2 * r, k)
            xy = np.stack([d * np.cos(a), d * np.sin(a)], axis=1)
            return xy[~f.inside(xy)]  # the gate's evidence is outside the body now
        ev = Evidence(ring(int(rng.integers(0, 60))), ring(int(rng.integers(0, 6))), ring(int(rng.integers(0, 6))))
        angle = float(rng.uniform(-math.pi, math.pi))
        want = _looped_blocked_at(gate, angle, ev)
        got = gate.check_turn(angle, None, evidence=ev)
        if want is None:
            assert got.allowed == angle and not got.reason, f"trial {trial}"
            continue
        blocked += 1
        allowed, what = shortened_turn(angle, want, gate.turn_step_rad)
        assert got.allowed == allowed and got.reason.endswith(what), f"trial {trial}"
        assert f"at {math.degrees(want):+.0f} deg" in got.reason, f"trial {trial}"
    assert 20 < blocked < 110  # both kinds of turn were tried
