"""The closed-loop sim's base is not the robot file: its odometry drifts from the world as a skid-steer base's does."""

from __future__ import annotations

import contextlib
import math

import numpy as np
import pytest

from sim.base_model import BaseImperfection

pytest.importorskip("pybullet", reason="needs the [sim] extra")


def test_each_seed_draws_a_base_within_the_documented_ranges() -> None:
    bases = [BaseImperfection.for_seed(s, 0.5) for s in range(60)]
    assert BaseImperfection.for_seed(7, 0.5) == bases[7], "the same seed must give the same base"
    for b in bases:
        assert 0.475 <= b.true_track_m <= 0.525
        assert 0.0 <= b.slip_linear <= 0.05 and 0.05 <= b.slip_angular <= 0.2
        assert b.odom_noise_m > 0 and b.rate_noise_radps > 0 and b.feedback_jitter_s > 0
    assert len({b.slip_angular for b in bases}) > 30, "episodes must not share one base"


def _yaw(T: np.ndarray) -> float:
    return math.atan2(T[1, 0], T[0, 0])


@pytest.mark.parametrize("seed", [8, 9])  # seeds whose floor takes 3.6 and 4.3 % of forward motion
def test_odometry_of_the_sim_closed_loop_drifts_from_the_truth(seed: int) -> None:
    """A metre forward by odometry (what places the gate's map and the memory) is a metre less the floor's slip in
    the world, a few centimetres, as a skid-steer base's wheel odometry is; a quarter turn stays within a degree
    (the base reports its body rate from a rate sensor, which sees the true turn)."""
    from runtime.config.robot import load_robot_config
    from runtime.sources.registry import SourceOptions
    from sim.plugin import plugin

    robot = load_robot_config("sim")
    limits = robot.base.base_limits()
    base_model = BaseImperfection.for_seed(seed, limits.track_m)
    with contextlib.ExitStack() as stack:
        rig = plugin.open_closed_loop(SourceOptions(seed=seed, width=160, height=120), limits, False, stack)
        frame = rig.source.read()
        p0_true, p0_odom = frame.T_world_cam[:2, 3].copy(), rig.pose_of(frame).T_world_cam[:2, 3].copy()
        moved = rig.base.forward(1.0)
        assert moved.ok, moved
        frame = rig.source.read()
        p1_true, p1_odom = frame.T_world_cam[:2, 3].copy(), rig.pose_of(frame).T_world_cam[:2, 3].copy()
        y0_true, y0_odom = _yaw(frame.T_world_cam), _yaw(rig.pose_of(rig.source.read()).T_world_cam)
        turned = rig.base.turn(math.radians(90))
        assert turned.ok, turned
        frame = rig.source.read()
        y1_true = _yaw(frame.T_world_cam)
        y1_odom = _yaw(rig.pose_of(frame).T_world_cam)
    odom_m, true_m = float(np.linalg.norm(p1_odom - p0_odom)), float(np.linalg.norm(p1_true - p0_true))
    assert abs(odom_m - 1.0) < 0.02, "the bridge ends the move on its odometry"
    shortfall = odom_m - true_m
    assert shortfall > 0.02, f"an ideal base: odometry {odom_m:.3f} m, world {true_m:.3f} m ({base_model})"
    assert abs(shortfall - odom_m * base_model.slip_linear) < 0.012, (shortfall, base_model)
    turn_err = math.degrees((y1_odom - y0_odom) - (y1_true - y0_true))
    assert abs(turn_err) < 1.0, turn_err
