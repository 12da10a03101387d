"""The obstacle gate against geometry computed by hand: walls and boxes at known places around a Scout Mini body."""

from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.config.robot import load_robot_config
from runtime.errors import ConfigError
from runtime.frames import Frame
from runtime.safety.config import SafetyConfig
from runtime.safety.footprint import Footprint
from runtime.safety.gate import ObstacleGate, shortened_turn

# camera 1.0 m above the base origin, looking forward: optical z = base x, optical x = -base y, optical y = -base z
T_BASE_CAM = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 1.0], [0, 0, 0, 1]], dtype=float)
K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
BODY = Footprint(length_m=0.612, width_m=0.58, height_m=1.35)  # bumper 0.306 m ahead of the origin
CONFIG = SafetyConfig(stop_distance_m=0.2)


def _frame(depth: np.ndarray) -> Frame:
    return Frame(np.zeros((240, 320, 3), np.uint8), depth.astype(np.float32), K, 0.0, 0.001)


def _box_points(x0: float, x1: float, y0: float, y1: float, z: float = 0.3, n: int = 12) -> np.ndarray:
    """A grid of world points on a box's horizontal slice (the robot sits at the world origin)."""
    xs, ys = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n))
    return np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], axis=1)


EMPTY = _frame(np.zeros((240, 320)))


def test_clear_path_is_not_shortened() -> None:
    d = ObstacleGate(T_BASE_CAM, BODY, CONFIG).check_forward(0.75, EMPTY)
    assert d.allowed_m == 0.75 and not d.shortened and d.reason == ""


def test_stop_distance_is_measured_from_the_bumper_not_the_origin() -> None:
    depth = np.full((240, 320), 1.2)  # a wall 1.2 m ahead of the origin = 0.894 m ahead of the bumper
    d = ObstacleGate(T_BASE_CAM, BODY, CONFIG).check_forward(2.0, _frame(depth))
    assert d.nearest_obstacle_m == pytest.approx(1.2 - 0.306)
    assert d.allowed_m == pytest.approx(1.2 - 0.306 - 0.2)
    assert "from the bumper" in d.reason and "shortened" in d.reason


def test_origin_offset_moves_the_bumper() -> None:
    body = Footprint(length_m=0.612, width_m=0.58, height_m=1.35, origin_x_m=-0.1)  # origin 0.1 m behind centre
    d = ObstacleGate(T_BASE_CAM, body, CONFIG).check_forward(2.0, _frame(np.full((240, 320), 1.2)))
    assert d.nearest_obstacle_m == pytest.approx(1.2 - 0.406)


def test_whole_steps_and_refusal() -> None:
    gate = ObstacleGate(T_BASE_CAM, BODY, CONFIG, step_m=0.25)
    assert gate.check_forward(2.0, _frame(np.full((240, 320), 1.3))).allowed_m == pytest.approx(0.75)
    refused = gate.check_forward(1.0, _frame(np.full((240, 320), 0.6)))
    assert refused.allowed_m == 0.0 and "refused" in refused.reason


def test_obstacle_beside_the_corridor_and_floor_are_ignored() -> None:
    depth = np.zeros((240, 320))
    depth[:, :40] = 1.0  # u < 40 -> y = (160-u)/300 * 1.0 > 0.4 m: beside the 0.29 + 0.05 m half-corridor
    depth[200:, :] = 2.0  # rows v >= 200 at 2 m lie at z <= 1 - 2 * 80 / 300 = 0.47 m, below this floor clearance
    gate = ObstacleGate(T_BASE_CAM, BODY, SafetyConfig(floor_clearance_m=0.5))
    assert gate.check_forward(2.0, _frame(depth)).allowed_m == 2.0


def test_memory_points_cover_the_blind_zone() -> None:
    T_world_base = np.eye(4)
    T_world_base[:3, 3] = [10.0, 5.0, 0.0]
    box = _box_points(10.7, 10.9, 4.9, 5.1)  # 0.7 m ahead of the origin, seen earlier, out of view now
    gate = ObstacleGate(T_BASE_CAM, BODY, CONFIG)
    d = gate.check_forward(1.0, EMPTY, memory_points_world=box, T_world_base=T_world_base)
    assert d.nearest_obstacle_m == pytest.approx(0.7 - 0.306) and d.allowed_m == pytest.approx(0.7 - 0.306 - 0.2)


def test_forward_is_checked_in_the_post_turn_heading() -> None:
    # a box 1.0 m out along the 45 degree heading: outside today's corridor, inside the one after the turn
    c = math.cos(math.radians(45))
    box = _box_points(1.0 * c - 0.15, 1.0 * c + 0.15, 1.0 * c - 0.15, 1.0 * c + 0.15)
    gate = ObstacleGate(T_BASE_CAM, BODY, CONFIG)
    assert gate.check_forward(1.5, EMPTY, box, np.eye(4)).allowed_m == 1.5  # straight on: clear
    after = gate.check_forward(1.5, EMPTY, box, np.eye(4), heading_rad=math.radians(45))
    assert after.shortened and "after the +45 deg turn" in after.reason
    assert after.nearest_obstacle_m < 1.0 - 0.306


def test_turn_into_a_box_inside_the_swept_circle_is_shortened_or_refused() -> None:
    # beside the left front corner: 0.36-0.5 m left, 0.1-0.3 m ahead of the origin; the corner sweeps r = 0.42 m
    box = _box_points(0.1, 0.3, 0.36, 0.5)
    gate = ObstacleGate(T_BASE_CAM, BODY, CONFIG, turn_step_rad=math.radians(15))
    assert BODY.swept_radius_m == pytest.approx(math.hypot(0.306, 0.29))
    left = gate.check_turn(math.radians(60), EMPTY, box, np.eye(4))
    assert left.shortened and abs(left.allowed) < math.radians(60) and "swept circle" in left.reason
    # a right turn swings the left front corner away from the box, but the left rear corner ... is far: allowed
    right = gate.check_turn(math.radians(-30), EMPTY, box, np.eye(4))
    assert not right.shortened


def test_turn_with_clear_surroundings_is_allowed() -> None:
    far = _box_points(1.5, 1.7, -0.1, 0.1)  # outside the swept circle
    gate = ObstacleGate(T_BASE_CAM, BODY, CONFIG)
    assert not gate.check_turn(math.radians(60), EMPTY, far, np.eye(4)).shortened


def test_bad_values_are_refused_with_the_key() -> None:
    with pytest.raises(ConfigError, match=r"\[body\] length_m"):
        Footprint(length_m=0)
    with pytest.raises(ConfigError, match=r"\[body\] origin_x_m"):
        Footprint(length_m=0.6, origin_x_m=0.5)
    with pytest.raises(ConfigError, match=r"\[safety\] stop_distance_m"):
        SafetyConfig(stop_distance_m=-1)
    with pytest.raises(ConfigError, match=r"\[safety\] accept_blind_zone"):
        SafetyConfig(accept_blind_zone="yes")
    with pytest.raises(ConfigError, match="T_base_cam"):
        ObstacleGate(np.eye(3))


def test_shipped_scout_mini_body() -> None:
    robot = load_robot_config("scout_mini_d435i")
    assert robot.body.length_m == pytest.approx(0.612) and robot.body.front_m == pytest.approx(0.306)
    assert robot.safety == SafetyConfig()  # the file states the shipped thresholds, nothing test-only


def test_robot_file_body_and_safety_keys_are_range_checked_with_the_file_named() -> None:
    from runtime.config.robot import robot_config_from_dict

    with pytest.raises(ConfigError, match=r"r\.toml: \[body\] width_m"):
        robot_config_from_dict({"body": {"width_m": 12.0}}, where="r.toml")
    with pytest.raises(ConfigError, match=r"r\.toml: \[safety\] camera_silence_s"):
        robot_config_from_dict({"safety": {"camera_silence_s": 0.0}}, where="r.toml")
    with pytest.raises(ConfigError, match=r"r\.toml: \[camera\] max_invalid_depth_frames"):
        robot_config_from_dict({"camera": {"max_invalid_depth_frames": 0}}, where="r.toml")
    with pytest.raises(ConfigError, match=r"\[safety\] has unknown key\(s\) \['robot_width_m'\]"):
        robot_config_from_dict({"safety": {"robot_width_m": 0.6}}, where="r.toml")  # the old key: moved to [body]


def test_shortened_turn_stops_at_the_last_whole_step_before_the_blocked_sample():
    # blocked at 40 deg: the last sample before it is 38 deg, 2 whole 15-degree steps of it are allowed
    allowed, what = shortened_turn(math.radians(90), math.radians(40), math.radians(15))
    assert math.degrees(allowed) == pytest.approx(30.0)
    assert what == "turn shortened +90 -> +30 deg"
    allowed, what = shortened_turn(math.radians(-90), math.radians(-40))  # no step: the last sample, sign kept
    assert math.degrees(allowed) == pytest.approx(-38.0)
    assert what == "turn shortened -90 -> -38 deg"
    assert shortened_turn(math.radians(90), math.radians(2), math.radians(15)) == (0.0, "turn refused")
