"""Every motion the loop commands, in the pybullet sim with the robot's body: the gate, the collision monitor and the
camera watchdog against boxes placed where the old corridor check could not see them. Real parts: the sim world with
a Scout Mini body, the AgileX simulated firmware on a virtual CAN bus, the real backend, perception and memory of the
tiny build; the policy's actions are scripted (a random-weight LLM cannot be told to turn into a box). Any contact of
the body with a wall or an object fails the test (the fixture checks after each test)."""

from __future__ import annotations

import math
import os
import threading
import time
from contextlib import ExitStack
from dataclasses import replace

import pytest

from firmware_bridge.factory import open_base
from firmware_bridge.sim.agilex import AgilexSimFirmware
from runtime.artifacts.manifest import load_build
from runtime.compat import get_compat
from runtime.config.robot import load_robot_config
from runtime.errors import FrameTimeout
from runtime.geometry.transforms import T_from_xy_yaw
from runtime.loop.app import load_models
from runtime.loop.navigator import Navigator
from runtime.memory.memory import Memory
from runtime.memory.onnx_networks import OnnxMemoryNetworks
from runtime.policy.actions import MOVE_STEP_M, TURN_STEP_RAD, Action
from runtime.poses.odometry_join import odometry_pose_join
from runtime.safety.collision_monitor import CollisionMonitor
from runtime.safety.gate import ObstacleGate
from runtime.sources import FrameSource
from sim.contacts import ContactWatch
from sim.source import SimFrameSource
from sim.world import SimWorld
from tests.test_loop_sim import ScriptedPolicy

ROBOT = load_robot_config("sim")  # the shipped body and [safety] thresholds, nothing test-only
FRONT_M = ROBOT.body.front_m


@pytest.fixture(scope="module")
def loaded(tiny_build):
    build = load_build(tiny_build)
    return build, load_models(build, get_compat(build.compat), max_steps=50)


@pytest.fixture()
def models(loaded):
    build, models = loaded
    return replace(models, memory=Memory(OnnxMemoryNetworks.from_build(build, models.sessions),
                                         get_compat(build.compat)))


class Rig:
    """World with the body, firmware, backend (Scout Mini limits), posed sim source, contact watch."""

    def __init__(self, stack: ExitStack) -> None:
        self.world = stack.enter_context(SimWorld(seed=0, width=160, height=120))
        b = ROBOT.body
        self.world.set_body(b.length_m, b.width_m, b.height_m, b.origin_x_m, b.origin_y_m)
        channel = f"safety-test-{os.getpid()}-{time.monotonic_ns()}"
        self.limits = ROBOT.base.base_limits()  # the firmware's track matches, so odometry is the true pose
        self.firmware = AgilexSimFirmware(channel=channel, interface="virtual", track_m=self.limits.track_m).start()
        stack.callback(self.firmware.stop)
        self.base = stack.enter_context(open_base("agilex", channel=channel, interface="virtual", limits=self.limits))
        self.source = SimFrameSource.from_pose_provider(self.world, self.firmware.true_pose,
                                                        origin_pose=self.world.start_pose, clock_fn=time.monotonic)
        self.pose_of = odometry_pose_join(self.base, self.world.T_base_cam, T_from_xy_yaw(*self.world.start_pose))
        self.watch = ContactWatch(self.world, self.firmware.true_pose, self.world.start_pose).start()
        stack.callback(self.watch.stop)

    def pose(self) -> tuple[float, float, float]:
        return self.watch.world_pose()

    def ahead(self, distance_m: float, left_m: float = 0.0, heading_rad: float = 0.0) -> tuple[float, float]:
        """World (x, y) `distance_m` ahead of the origin along its heading + `heading_rad`, `left_m` to the left."""
        x, y, yaw = self.pose()
        a = yaw + heading_rad
        c, s = math.cos(a), math.sin(a)
        return x + distance_m * c - left_m * s, y + distance_m * s + left_m * c

    def navigator(self, models, policy, source: FrameSource | None = None, **kw) -> Navigator:
        source = source or self.source
        gate = ObstacleGate(self.world.T_base_cam, ROBOT.body, ROBOT.safety, MOVE_STEP_M, TURN_STEP_RAD)
        monitor = CollisionMonitor(source, self.base, self.world.T_base_cam, ROBOT.body, ROBOT.safety,
                                   self.limits.max_linear_mps, capture_time=lambda f: f.stamp_s)
        return Navigator(source, models.perception, models.memory, policy, gate, "go to the box", base=self.base,
                         pose_of=self.pose_of, monitor=monitor, contacts=self.watch.snapshot,
                         capture_time=lambda f: f.stamp_s, **kw)


@pytest.fixture()
def rig():
    with ExitStack() as stack:
        r = Rig(stack)
        yield r
        r.watch.sample()
        snap = r.watch.snapshot()
        assert snap["contacts"] == 0, f"the robot's body touched something: {snap['events']}"


def test_turn_then_move_into_a_box_only_the_post_turn_corridor_holds(models, rig) -> None:
    heading = 3 * TURN_STEP_RAD  # 45 deg left: the box is outside the pre-turn view and corridor
    bx, by = rig.ahead(1.35, heading_rad=heading)
    rig.world.add_box((bx, by), size_m=(0.4, 0.4, 0.9), name="side box")
    policy = ScriptedPolicy([Action(stop=False, turn_rad=heading, forward_m=2.0)])
    result = rig.navigator(models, policy).run(max_steps=2)
    first = result.steps[0]
    turn, *forward = first.motions
    assert turn["kind"] == "turn" and turn["reason"] == "done"
    assert "after the turn" in first.gate, first.gate
    assert not forward or forward[0]["commanded"] < 2.0
    assert result.contacts == 0 and first.contacts == 0


def test_turn_into_a_box_beside_the_robot_is_refused(models, rig) -> None:
    # drive past a box whose near face is 0.40 m left of the path (outside the 0.34 m half-corridor), then turn left
    # into it: the body's front-left corner sweeps 0.42 m; only the memory has seen the box by then
    bx, by = rig.ahead(1.30, left_m=0.55)
    rig.world.add_box((bx, by), size_m=(0.4, 0.3, 0.9), name="box beside the path")
    policy = ScriptedPolicy([Action(stop=False, forward_m=1.25), Action(stop=False, turn_rad=4 * TURN_STEP_RAD)])
    result = rig.navigator(models, policy).run(max_steps=3)
    first, second = result.steps[0], result.steps[1]
    assert [m["reason"] for m in first.motions] == ["done"], first.gate
    assert "swept circle" in second.gate, second.gate
    turned = [m for m in second.motions if m["kind"] == "turn"]
    assert not turned or abs(turned[0]["commanded"]) < 4 * TURN_STEP_RAD


@pytest.mark.parametrize("obstacle", ["thin post", "low box"])
def test_thin_post_and_low_box_ahead_stop_the_forward_short(models, rig, obstacle) -> None:
    if obstacle == "thin post":  # 4 cm wide: a few pixels
        rig.world.add_box(rig.ahead(1.8), size_m=(0.04, 0.04, 1.0), name=obstacle)
    else:  # 12 cm tall: below a level camera's view within 3 m
        rig.world.add_box(rig.ahead(2.25), size_m=(0.4, 0.5, 0.12), name=obstacle)
    policy = ScriptedPolicy([Action(stop=False, forward_m=2.0)])
    result = rig.navigator(models, policy).run(max_steps=2)
    first = result.steps[0]
    assert "shortened" in first.gate or "refused" in first.gate, first.gate
    assert all(m["commanded"] < 2.0 for m in first.motions)


def test_box_appearing_during_a_forward_stops_the_base_before_contact(models, rig) -> None:
    added = {}

    def pop_up() -> None:  # a person steps in 0.9 m ahead of the moving bumper
        added["id"] = rig.world.add_box(rig.ahead(FRONT_M + 0.9 + 0.2), size_m=(0.4, 0.4, 1.3), name="popup")

    policy = ScriptedPolicy([Action(stop=False, forward_m=1.5)])
    threading.Timer(0.9, pop_up).start()
    result = rig.navigator(models, policy).run(max_steps=1)
    (motion,) = result.steps[0].motions
    kinds = [i["kind"] for i in result.steps[0].safety]
    assert "id" in added and "stop_zone" in kinds, (kinds, motion)
    assert motion["reason"] == "monitor_stop" and motion["achieved"] < 1.5
    rig.watch.sample()
    assert rig.watch.snapshot()["min_clearance_m"] > 0.0
    assert "reset_refused" not in kinds, "the monitor's stop could not be reset"


class CameraStops(FrameSource):
    """Delivers frames until `stop_after_s` after the first motion frame, then nothing for `gap_s`, then resumes."""

    def __init__(self, inner: FrameSource, firmware, gap_s: float = 1.5) -> None:
        self.inner, self.firmware, self.gap_s = inner, firmware, gap_s
        self.silent_until = None

    def read(self, timeout_s: float = 1.0):
        v, _ = self.firmware.true_velocity()
        if self.silent_until is None and v > 0.3:
            self.silent_until = time.monotonic() + self.gap_s
        if self.silent_until is not None and time.monotonic() < self.silent_until:
            time.sleep(min(timeout_s, self.silent_until - time.monotonic()))
            raise FrameTimeout("camera: no frame")
        return self.inner.read(timeout_s)


def test_camera_that_stops_during_a_motion_stops_the_base(models, rig) -> None:
    camera = CameraStops(rig.source, rig.firmware)
    policy = ScriptedPolicy([Action(stop=False, forward_m=1.5)])
    result = rig.navigator(models, policy, source=camera).run(max_steps=1)
    (motion,) = result.steps[0].motions
    (silent,) = [i for i in result.steps[0].safety if i["kind"] == "camera_silent"]
    assert silent["silent_ms"] >= ROBOT.safety.camera_silence_s * 1e3  # reported rounded to 0.1 ms
    assert motion["reason"] == "monitor_stop" and motion["achieved"] < 1.5
    assert rig.firmware.true_velocity() == (0.0, 0.0)
