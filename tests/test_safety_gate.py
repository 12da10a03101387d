"""The obstacle gate against geometry computed by hand: a wall of known distance in front of a level camera."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.errors import ConfigError
from runtime.frames import Frame
from runtime.safety.gate import GateConfig, ObstacleGate

# camera 1.0 m above the base origin, looking forward: optical z = base x, optical x = -base y, optical y = -base z
T_BASE_CAM = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 1.0], [0, 0, 0, 1]], dtype=float)
K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])


def _frame(depth: np.ndarray) -> Frame:
    return Frame(np.zeros((240, 320, 3), np.uint8), depth.astype(np.float32), K, 0.0, 0.001)


def test_clear_path_is_not_shortened() -> None:
    gate = ObstacleGate(T_BASE_CAM)
    d = gate.check_forward(0.75, _frame(np.zeros((240, 320))))
    assert d.allowed_m == 0.75 and not d.shortened and d.reason == ""


def test_wall_ahead_shortens_to_stop_distance() -> None:
    depth = np.full((240, 320), 1.2)  # a wall 1.2 m ahead filling the view
    gate = ObstacleGate(T_BASE_CAM, GateConfig(stop_distance_m=0.2))
    d = gate.check_forward(2.0, _frame(depth))
    assert d.nearest_obstacle_m == pytest.approx(1.2)
    assert d.allowed_m == pytest.approx(1.0)
    assert "shortened" in d.reason


def test_wall_ahead_rounds_down_to_whole_steps_and_can_refuse() -> None:
    gate = ObstacleGate(T_BASE_CAM, GateConfig(stop_distance_m=0.2), step_m=0.25)
    assert gate.check_forward(2.0, _frame(np.full((240, 320), 1.1))).allowed_m == pytest.approx(0.75)
    refused = gate.check_forward(1.0, _frame(np.full((240, 320), 0.3)))
    assert refused.allowed_m == 0.0 and "refused" in refused.reason


def test_obstacle_beside_the_corridor_and_floor_are_ignored() -> None:
    depth = np.zeros((240, 320))
    depth[:, :40] = 1.0  # a wall segment far to the left: u < 40 -> y = (160-u)/300 * 1.0 > 0.4 m
    depth[200:, :] = 1.0  # rows v >= 200 at 1 m range lie at z = 1 - (v-120)/300 <= 0.73 m: below the 0.8 m clearance
    gate = ObstacleGate(T_BASE_CAM, GateConfig(robot_width_m=0.5, side_margin_m=0.05, floor_clearance_m=0.8))
    d = gate.check_forward(2.0, _frame(depth))
    assert d.allowed_m == 2.0, d.reason


def test_memory_points_cover_the_blind_zone() -> None:
    gate = ObstacleGate(T_BASE_CAM, GateConfig(stop_distance_m=0.2, min_points=5))
    T_world_base = np.eye(4)
    T_world_base[:3, 3] = [10.0, 5.0, 0.0]
    box = np.array([[10.5, 5.0 + dy, 0.3] for dy in np.linspace(-0.1, 0.1, 10)])  # 0.5 m ahead, world frame
    d = gate.check_forward(1.0, _frame(np.zeros((240, 320))), memory_points_world=box, T_world_base=T_world_base)
    assert d.nearest_obstacle_m == pytest.approx(0.5) and d.allowed_m == pytest.approx(0.3)


def test_bad_config_is_refused_with_the_field_name() -> None:
    with pytest.raises(ConfigError, match="robot_width_m"):
        GateConfig(robot_width_m=0)
