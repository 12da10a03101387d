"""The 2D lidar in the safety layers, closed loop: the sim world's ray casts behind the RPLidar pty, the real driver,
the AgileX firmware on a virtual bus and the real backend. Without models: the gate is asked through the `Driver`,
motions run under the `CollisionMonitor` directly."""

from __future__ import annotations

import math
import os
import threading
import time
from contextlib import ExitStack

import numpy as np
import pytest

from firmware_bridge.factory import open_base
from firmware_bridge.sim.agilex import AgilexSimFirmware
from runtime.config.robot import load_robot_config
from runtime.geometry.transforms import T_from_xy_yaw
from runtime.loop.drive import Driver
from runtime.poses.odometry_join import odometry_pose_join
from runtime.safety.collision_monitor import CollisionMonitor
from runtime.safety.gate import ObstacleGate
from runtime.sensors.lidar import RPLidar
from runtime.sensors.lidar.points import LidarFeed
from runtime.sources import FrameSource
from sim.contacts import ContactWatch
from sim.lidar import start_sim_lidar
from sim.source import SimFrameSource
from sim.world import SimWorld

ROBOT = load_robot_config("sim_lidar")  # the shipped sim robot with its [lidar], nothing test-only
FRONT_M = ROBOT.body.front_m


class Rig:
    def __init__(self, stack: ExitStack) -> None:
        self.world = stack.enter_context(SimWorld(seed=0, width=160, height=120))
        b = ROBOT.body
        self.world.set_body(b.length_m, b.width_m, b.height_m, b.origin_x_m, b.origin_y_m)
        channel = f"lidar-test-{os.getpid()}-{time.monotonic_ns()}"
        self.limits = ROBOT.base.base_limits()
        self.firmware = AgilexSimFirmware(channel=channel, interface="virtual", track_m=self.limits.track_m).start()
        stack.callback(self.firmware.stop)
        self.base = stack.enter_context(open_base("agilex", channel=channel, interface="virtual", limits=self.limits))
        origin = self.world.start_pose
        self.source = SimFrameSource.from_pose_provider(self.world, self.firmware.true_pose, origin_pose=origin,
                                                        clock_fn=time.monotonic)
        self.pose_of = odometry_pose_join(self.base, self.world.T_base_cam, T_from_xy_yaw(*origin))
        self.sim_lidar = start_sim_lidar(self.world, self.firmware.true_pose, origin, ROBOT.lidar, b)
        stack.callback(self.sim_lidar.stop)
        self.reader = RPLidar(self.sim_lidar.port).start()
        stack.callback(self.reader.close)
        self.reader.read(2.0)
        self.lidar = LidarFeed(self.reader, ROBOT.lidar)
        self.watch = ContactWatch(self.world, self.firmware.true_pose, origin).start()
        stack.callback(self.watch.stop)

    def ahead(self, distance_m: float, left_m: float = 0.0) -> tuple[float, float]:
        x, y, yaw = self.watch.world_pose()
        c, s = math.cos(yaw), math.sin(yaw)
        return x + distance_m * c - left_m * s, y + distance_m * s + left_m * c

    def monitor(self, source: FrameSource | None = None, lidar: bool = True) -> CollisionMonitor:
        return CollisionMonitor(source or self.source, self.base, self.world.T_base_cam, ROBOT.body, ROBOT.safety,
                                self.limits.max_linear_mps, capture_time=lambda f: f.stamp_s,
                                lidar=self.lidar if lidar else None)

    def driver(self, lidar: bool = True) -> Driver:
        gate = ObstacleGate(self.world.T_base_cam, ROBOT.body, ROBOT.safety)
        return Driver(gate, self.base, self.monitor(lidar=lidar), lambda: None, lambda t: None, self.pose_of)

    def frame(self):
        return self.pose_of(self.source.read(1.0))


@pytest.fixture()
def rig():
    with ExitStack() as stack:
        r = Rig(stack)
        yield r
        r.watch.sample()
        snap = r.watch.snapshot()
        assert snap["contacts"] == 0, f"the robot's body touched something: {snap['events']}"


def test_a_turn_into_a_box_no_frame_has_seen_is_refused_with_the_lidar_only(rig) -> None:
    # a box right beside the body, 0.15 m from its left side: outside the camera's view, low enough for the lidar
    rig.world.add_box(rig.ahead(0.0, left_m=ROBOT.body.left_m + 0.15 + 0.15), size_m=(0.3, 0.3, 0.5), name="side")
    time.sleep(0.25)  # a scan with the box in it
    frame = rig.frame()
    turn, forward, reasons = rig.driver(lidar=False).plan(math.pi / 2, 0.0, frame)
    assert turn == pytest.approx(math.pi / 2) and not reasons  # the camera alone does not know the box
    turn, forward, reasons = rig.driver().plan(math.pi / 2, 0.0, frame)
    assert abs(turn) < math.pi / 2 - 0.01 and "swept circle" in reasons[0], reasons


class BlindCamera(FrameSource):
    """The monitor's camera delivers frames on time but without depth: only the lidar can see the obstacle."""

    def __init__(self, inner: FrameSource) -> None:
        self.inner = inner

    def read(self, timeout_s: float = 1.0):
        frame = self.inner.read(timeout_s)
        frame.depth_m = np.zeros_like(frame.depth_m)
        return frame


def test_a_box_appearing_at_lidar_height_during_a_forward_stops_the_base(rig) -> None:
    added = {}

    def pop_up() -> None:  # once the base has driven 0.3 m: 0.9 m ahead of the moving bumper, 0.3 m tall
        deadline = time.monotonic() + 10.0
        while rig.firmware.true_pose()[0] < 0.3 and time.monotonic() < deadline:
            time.sleep(0.01)
        added["id"] = rig.world.add_box(rig.ahead(FRONT_M + 0.9 + 0.15), size_m=(0.3, 0.3, 0.3), name="low")

    threading.Thread(target=pop_up, daemon=True).start()
    monitor = rig.monitor(BlindCamera(rig.source))
    result, interventions = monitor.run("forward", 1.5, lambda: rig.base.forward(1.5))
    stops = [i for i in interventions if i["kind"] == "stop_zone"]
    assert "id" in added and stops and stops[0]["source"] == "lidar", (interventions, result)
    assert result.achieved < 1.5 and monitor.scans_seen >= 3
    rig.watch.sample()
    assert rig.watch.snapshot()["min_clearance_m"] > 0.0


def test_a_lidar_that_stops_spinning_during_a_motion_stops_the_base(rig) -> None:
    stalled = {}

    def stall() -> None:  # once the base has driven 0.2 m
        deadline = time.monotonic() + 10.0
        while rig.firmware.true_pose()[0] < 0.2 and time.monotonic() < deadline:
            time.sleep(0.01)
        rig.sim_lidar.spinning = False
        stalled["t_s"] = time.monotonic()

    threading.Thread(target=stall, daemon=True).start()
    result, interventions = rig.monitor().run("forward", 1.5, lambda: rig.base.forward(1.5))
    silent = [i for i in interventions if i["kind"] == "lidar_silent"]
    assert silent and "stopped spinning" in silent[0]["detail"], (interventions, result)
    assert silent[0]["t_s"] - stalled["t_s"] < ROBOT.lidar.max_age_s + 0.15  # within a watch period of the bound
    assert result.achieved < 1.5 and result.reason == "stopped"
    deadline = time.monotonic() + 1.0  # the base brakes at its deceleration limit
    while rig.firmware.true_velocity() != (0.0, 0.0) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert rig.firmware.true_velocity() == (0.0, 0.0)
    rig.base.reset()
    turn, forward, reasons = rig.driver().plan(0.5, 1.0, rig.frame())  # still stale: nothing moves
    assert (turn, forward) == (0.0, 0.0) and "motion refused" in reasons[0]


def test_the_slow_zone_caps_the_speed_and_lifts_the_cap_once_clear(rig) -> None:
    stop_m, slow_m = ROBOT.safety.zones_m(rig.limits.max_linear_mps)
    cap_mps = ROBOT.safety.slow_ratio * rig.limits.max_linear_mps
    events = {}

    def step_in_and_out() -> None:  # a person steps into the slow zone (beyond the stop zone), then out again
        deadline = time.monotonic() + 10.0
        while rig.firmware.true_pose()[0] < 0.3 and time.monotonic() < deadline:
            time.sleep(0.005)
        box = rig.world.add_box(rig.ahead(FRONT_M + (stop_m + slow_m) / 2 + 0.15), size_m=(0.3, 0.3, 1.3))
        # they stay until the monitor has capped the speed (a fixed stay missed every scan on a loaded machine)
        seen_by = time.monotonic() + 3.0
        while rig.base.speed_cap_mps is None and time.monotonic() < seen_by:
            time.sleep(0.005)
        time.sleep(0.05)
        rig.world.remove_object(box)
        events["out_s"] = time.monotonic()

    threading.Thread(target=step_in_and_out, daemon=True).start()
    result, interventions = rig.monitor().run("forward", 2.0, lambda: rig.base.forward(2.0))
    kinds = [i["kind"] for i in interventions]
    assert result.ok and "stop_zone" not in kinds, (interventions, result)
    slow = next(i for i in interventions if i["kind"] == "slow_zone")
    clear = next(i for i in interventions if i["kind"] == "slow_zone_clear")
    assert slow["applied"] and slow["cap_mps"] == pytest.approx(cap_mps) and not clear["at_end"]
    assert clear["t_s"] >= events["out_s"] + ROBOT.safety.slow_clear_s - 0.05
    tick_s = rig.limits.control_period_s
    sent = [(t, v) for t, v, _ in list(rig.firmware.commands)]
    capped = [v for t, v in sent if slow["t_s"] + tick_s + 0.03 < t < clear["t_s"]]
    assert capped and max(capped) <= cap_mps + 1e-3, capped
    assert max(v for t, v in sent if t > clear["t_s"]) > cap_mps + 0.05  # back up to speed once clear
    assert rig.base.speed_cap_mps is None


def test_without_a_lidar_a_turn_into_floor_no_frame_has_shown_is_refused_unless_accepted(rig) -> None:
    from dataclasses import replace

    from runtime.frames import Frame
    from runtime.safety.observed import check_turn_observed

    frame = rig.frame()
    strict = ObstacleGate(rig.world.T_base_cam, ROBOT.body, replace(ROBOT.safety, accept_unobserved_turns=False))
    driver = Driver(strict, rig.base, rig.monitor(lidar=False), lambda: None, lambda t: None, rig.pose_of)
    turn, _, reasons = driver.plan(math.pi / 2, 0.0, frame)
    assert abs(turn) < math.pi / 2 and "unobserved space in the turn's sweep" in reasons[-1], reasons
    assert "accept_unobserved_turns = true" in reasons[-1]
    # once frames have shown the floor all around (the robot looked about from here), the same turn is allowed
    T0 = frame.T_world_base
    for yaw in np.radians([45, 90, 135, 180, 225, 270, 315]):
        T_world_base = T0 @ T_from_xy_yaw(0.0, 0.0, yaw)
        T_world_cam = T_world_base @ rig.world.T_base_cam
        rgb, depth, _ = rig.world.render(T_world_cam)
        driver.observed.add(Frame(rgb=rgb, depth_m=depth, K=rig.world.K, stamp_s=time.monotonic(),
                                  depth_scale_m=0.001, T_world_cam=T_world_cam, T_world_base=T_world_base))
    # the camera's blind zone in front of the bumper is never in view: the body stood on it (backing in) or not
    assert check_turn_observed(strict, math.pi / 2, driver.observed, T0).shortened
    driver.observed._merge(np.array([[T0[0, 3] + dx, T0[1, 3] + dy] for dx in np.arange(-1, 1, 0.05)
                                     for dy in np.arange(-1, 1, 0.05)]), T0[:2, 3])
    assert not check_turn_observed(strict, math.pi / 2, driver.observed, T0).reason
    # the robot file's acceptance, and a lidar, take the check away
    turn, _, reasons = rig.driver(lidar=False).plan(math.pi / 2, 0.0, frame)  # sim_lidar.toml accepts
    assert turn == pytest.approx(math.pi / 2) and not reasons
    lidar_driver = Driver(strict, rig.base, rig.monitor(lidar=True), lambda: None, lambda t: None, rig.pose_of)
    turn, _, reasons = lidar_driver.plan(math.pi / 2, 0.0, frame)
    assert turn == pytest.approx(math.pi / 2) and not reasons, reasons
