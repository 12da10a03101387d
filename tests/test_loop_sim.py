"""The runtime loop end to end in the sim: real perception, memory, gate, AgileX backend and simulated firmware.

The motion and fault tests script the policy's actions (a random-weight LLM cannot be told to drive 0.5 m); the
stall test and the CLI tests run the real ONNX policy of the tiny build.
"""

from __future__ import annotations

import math
import os
import signal
import threading
import time
from contextlib import ExitStack
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("pybullet", reason="needs the [sim] extra")

from firmware_bridge.factory import open_base
from firmware_bridge.sim.agilex import AgilexSimFirmware
from runtime.artifacts.manifest import load_build
from runtime.compat import get_compat
from runtime.errors import FrameTimeout
from runtime.geometry.transforms import T_from_xy_yaw
from runtime.loop.app import load_models
from runtime.loop.navigator import Navigator
from runtime.memory.memory import Memory
from runtime.memory.onnx_networks import OnnxMemoryNetworks
from runtime.policy.actions import MOVE_STEP_M, TURN_STEP_RAD, Action
from runtime.policy.policy import PolicyStep, StepStats
from runtime.poses.odometry_join import odometry_pose_join
from runtime.safety.config import SafetyConfig
from runtime.safety.footprint import Footprint
from runtime.safety.gate import ObstacleGate
from runtime.sources import FrameSource
from sim.contacts import ContactWatch
from sim.source import SimFrameSource
from sim.world import SimWorld


class ScriptedPolicy:
    """Returns the given actions in order (then stop), with the stats record the real policy fills."""

    def __init__(self, actions: list[Action]) -> None:
        self.actions = list(actions)
        self.calls = 0

    def step(self, inp) -> PolicyStep:
        self.calls += 1
        action = self.actions.pop(0) if self.actions else Action.make_stop(reason="script ended")
        return PolicyStep(action, action.describe(), [], StepStats(prompt_tokens=1))


class GappySource(FrameSource):
    """Wraps a source; after `after` frames it times out `gap` times (a camera that stops sending), then resumes."""

    def __init__(self, inner: FrameSource, after: int, gap: int, on_gap=None) -> None:
        self.inner, self.after, self.gap, self.on_gap = inner, after, gap, on_gap
        self.delivered = 0

    def read(self, timeout_s: float = 1.0):
        if self.delivered == self.after and self.gap > 0:
            self.gap -= 1
            if self.on_gap:
                self.on_gap()
            time.sleep(0.05)
            raise FrameTimeout("sim camera: no frame within 0.05 s")
        self.delivered += 1
        return self.inner.read(timeout_s)


@pytest.fixture(scope="module")
def loaded(tiny_build):
    build = load_build(tiny_build)
    return build, load_models(build, get_compat(build.compat), max_steps=50)


@pytest.fixture()
def models(loaded):
    """The module's sessions and perception with a fresh, empty memory for each test."""
    build, models = loaded
    memory = Memory(OnnxMemoryNetworks.from_build(build, models.sessions), get_compat(build.compat))
    return replace(models, memory=memory)


@pytest.fixture()
def closed_loop():
    """Sim world at 320x240 + AgilexSimFirmware on a private virtual bus + the AgileX backend; odometry pose join."""
    with ExitStack() as stack:
        world = stack.enter_context(SimWorld(seed=0, width=320, height=240))
        world.set_body(0.612, 0.58, 1.35)
        channel = f"loop-test-{os.getpid()}-{time.monotonic_ns()}"
        firmware = AgilexSimFirmware(channel=channel, interface="virtual").start()
        stack.callback(firmware.stop)
        base = stack.enter_context(open_base("agilex", channel=channel, interface="virtual", limits="test"))
        T_world_odom = T_from_xy_yaw(*world.start_pose)
        source = SimFrameSource.from_pose_provider(world, firmware.true_pose, origin_pose=world.start_pose)

        pose_of = odometry_pose_join(base, world.T_base_cam, T_world_odom)
        watch = ContactWatch(world, firmware.true_pose, world.start_pose).start()
        stack.callback(watch.stop)

        yield world, firmware, base, source, pose_of
        watch.stop()
        assert watch.snapshot()["contacts"] == 0, f"the robot's body touched something: {watch.snapshot()}"


def _navigator(models, closed_loop, policy, **kw) -> Navigator:
    world, firmware, base, source, pose_of = closed_loop
    source = kw.pop("source", source)
    # the world's start pose is clear around the body (the operator's premise), as the sim robot file says
    gate = ObstacleGate(world.T_base_cam, Footprint(), SafetyConfig(accept_unobserved_turns=True), MOVE_STEP_M,
                        TURN_STEP_RAD)
    return Navigator(source, models.perception, models.memory, policy, gate, "go to the table", base=base,
                     pose_of=pose_of, **kw)


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def test_scripted_motions_move_the_sim_robot_exactly(models, closed_loop) -> None:
    world, firmware, base, source, _ = closed_loop
    x0, y0, yaw0 = firmware.true_pose()
    policy = ScriptedPolicy([Action(stop=False, turn_rad=math.radians(30)), Action(stop=False, forward_m=0.5)])
    result = _navigator(models, closed_loop, policy).run(max_steps=5)
    assert result.ended_by == "stop" and len(result.steps) == 3
    assert [m["reason"] for s in result.steps for m in s.motions] == ["done", "done"]
    x1, y1, yaw1 = firmware.true_pose()
    assert abs(_wrap(yaw1 - yaw0) - math.radians(30)) < math.radians(1.0)
    assert abs(math.hypot(x1 - x0, y1 - y0) - 0.5) < 0.005
    assert models.memory.summary()["points"] > 0 and models.memory.summary()["frames"] == 3


def test_camera_gap_holds_the_base_and_keeps_the_memory(models, closed_loop) -> None:
    world, firmware, base, source, _ = closed_loop
    speeds = []
    gappy = GappySource(source, after=1, gap=3, on_gap=lambda: speeds.append(firmware.true_velocity()))
    policy = ScriptedPolicy([Action(stop=False, forward_m=0.25), Action(stop=False, forward_m=0.25)])
    counts = []
    nav = _navigator(models, closed_loop, policy, source=gappy,
                     on_step=lambda r: counts.append(models.memory.summary()["points"]))
    result = nav.run(max_steps=5)
    assert result.frame_timeouts == 3
    assert len(result.steps) == 3 and result.ended_by == "stop"  # it resumed after the gap
    assert all(abs(v) < 1e-6 and abs(w) < 1e-6 for v, w in speeds), speeds
    assert counts[1] >= counts[0] > 0, "the memory was lost across the camera gap"


def test_estop_mid_motion_halts_the_loop_and_latches(models, closed_loop) -> None:
    world, firmware, base, source, _ = closed_loop
    policy = ScriptedPolicy([Action(stop=False, forward_m=1.5), Action(stop=False, forward_m=0.5)])
    threading.Timer(0.8, firmware.inject_estop).start()
    result = _navigator(models, closed_loop, policy).run(max_steps=5)
    assert result.ended_by == "halted:e-stopped"
    assert policy.calls == 1, "the loop went on deciding after the e-stop"
    assert base.status().latched is not None
    x0 = firmware.true_pose()
    time.sleep(0.3)
    assert firmware.true_pose() == x0 and firmware.true_velocity() == (0.0, 0.0)


def test_gate_stops_short_of_a_box_in_the_way(models, closed_loop) -> None:
    world, firmware, base, source, _ = closed_loop
    x, y, yaw = world.start_pose
    box_x, box_y = x + 1.2 * math.cos(yaw), y + 1.2 * math.sin(yaw)
    world.add_box((box_x, box_y), size_m=(0.4, 0.6, 0.6), rgb=(0.9, 0.1, 0.1), name="obstacle")
    policy = ScriptedPolicy([Action(stop=False, forward_m=2.0)])
    result = _navigator(models, closed_loop, policy).run(max_steps=3)
    first = result.steps[0]
    assert "shortened" in first.gate or "refused" in first.gate
    (motion,) = first.motions
    # the box's near face is 1.0 m ahead of the base origin, 0.694 m ahead of the bumper; stop distance 0.25 m from
    # the bumper, rounded down to 0.25 m steps
    assert motion["commanded"] == pytest.approx(0.25)
    tx, ty, _ = firmware.true_pose()
    assert math.hypot(tx, ty) + 0.306 < 1.0 - 0.25


def test_llm_stall_is_reported_and_the_base_stays_at_rest(tiny_build, closed_loop) -> None:
    world, firmware, base, source, _ = closed_loop
    build = load_build(tiny_build)
    models = load_models(build, get_compat(build.compat), llm_stall_s=1e-4)
    moving_during_llm = []
    models.policy.watchdog.on_stall = lambda elapsed: moving_during_llm.append(firmware.true_velocity())
    result = _navigator(models, closed_loop, models.policy).run(max_steps=1)
    assert result.stalls == 1 and result.steps[0].policy["stalled"]
    assert "exceeded its bound" in result.steps[0].note and "discarded" in result.steps[0].note
    assert result.steps[0].motions == [], "a decision made on a stale frame was executed"
    assert moving_during_llm and all(v == (0.0, 0.0) for v in moving_during_llm)


def test_frames_carry_odometry_poses(models, closed_loop) -> None:
    world, firmware, base, source, pose_of = closed_loop
    frame = pose_of(source.read())
    x, y, yaw = firmware.true_pose()
    expected = T_from_xy_yaw(*world.start_pose) @ T_from_xy_yaw(x, y, yaw) @ world.T_base_cam
    np.testing.assert_allclose(frame.T_world_cam, expected, atol=0.01)


def test_after_a_halt_the_loop_waits_for_reset_then_goes_on(models, closed_loop) -> None:
    world, firmware, base, source, _ = closed_loop
    policy = ScriptedPolicy([Action(stop=False, forward_m=1.5), Action(stop=False, forward_m=0.25)])
    threading.Timer(0.8, firmware.inject_estop).start()
    halts = []

    def operator(reason: str) -> bool:
        halts.append(reason)
        assert policy.calls == 1, "the loop decided again before the reset"
        firmware.inject_estop(False)  # the operator releases the e-stop ...
        time.sleep(0.1)
        base.reset()  # ... and resets the bridge
        return True

    result = _navigator(models, closed_loop, policy, on_halt=operator).run(max_steps=5)
    assert halts == ["e-stopped"]
    assert result.ended_by == "stop" and policy.calls == 3
    assert result.steps[1].motions[0]["reason"] == "done"


def test_feedback_lost_mid_motion_halts_with_the_reason(models, closed_loop) -> None:
    world, firmware, base, source, _ = closed_loop
    policy = ScriptedPolicy([Action(stop=False, forward_m=1.5)])
    threading.Timer(0.8, firmware.pause_feedback).start()
    result = _navigator(models, closed_loop, policy).run(max_steps=5)
    assert result.ended_by == "halted:feedback_stale" and result.exit_code == 1
    time.sleep(0.7)  # the base's own 500 ms timeout has fired by now, whatever the host sent last
    assert firmware.true_velocity() == (0.0, 0.0)


def test_sigint_mid_motion_stops_the_base_at_once(models, closed_loop) -> None:
    world, firmware, base, source, _ = closed_loop
    policy = ScriptedPolicy([Action(stop=False, forward_m=1.5), Action(stop=False, forward_m=1.5)])
    x0, y0, _ = firmware.true_pose()
    fired = {}

    def interrupt() -> None:
        fired["t"] = time.monotonic()
        signal.raise_signal(signal.SIGINT)

    threading.Timer(1.0, interrupt).start()
    result = _navigator(models, closed_loop, policy).run(max_steps=5)
    stopped_after_s = time.monotonic() - fired["t"]
    assert result.ended_by == "signal:SIGINT" and policy.calls == 1
    (motion,) = result.steps[0].motions
    assert motion["reason"] in ("preempted", "stopped") and motion["achieved"] < 1.4
    assert stopped_after_s < 1.0, "the motion ran on after the signal"
    time.sleep(0.3)
    x1, y1, _ = firmware.true_pose()
    assert firmware.true_velocity() == (0.0, 0.0)
    assert math.hypot(x1 - x0, y1 - y0) < 1.4
