"""Closed-loop discrete motions on both backends against the simulated firmwares' true pose, limits and clipping,
the latch, preemption and bad arguments."""

from __future__ import annotations

import itertools
import math
import threading
import time

import pytest

from firmware_bridge.errors import BridgeConfigError, BridgeError
from firmware_bridge.factory import open_base
from firmware_bridge.limits import BaseLimits, get_base_limits
from firmware_bridge.sim.agilex import AgilexSimFirmware
from firmware_bridge.sim.kobuki import KobukiSimFirmware

_ids = itertools.count()
DIST_TOL_M = 0.005
ANGLE_TOL_RAD = math.radians(1.0)


@pytest.fixture(params=["agilex", "kobuki"])
def rig(request):
    """(simulated firmware, started base) for each backend, with the short-motion test profile."""
    if request.param == "agilex":
        sim = AgilexSimFirmware(channel=f"motion-{next(_ids)}", track_m=0.5).start()
        base = open_base("agilex", channel=sim.channel, interface="virtual", limits="test")
    else:
        sim = KobukiSimFirmware().start()
        base = open_base("kobuki", channel=sim.port, limits="test")
    yield sim, base
    base.close()
    sim.stop()


def test_forward_and_turns_end_within_tolerance_of_true_pose(rig) -> None:
    sim, base = rig
    r = base.forward(0.5)
    x, y, yaw = sim.true_pose()
    assert r.ok and r.reason == "done" and r.measured
    assert abs(x - 0.5) <= DIST_TOL_M and abs(y) <= DIST_TOL_M
    assert abs(r.achieved - 0.5) <= DIST_TOL_M
    assert 0.9 < r.duration_s < 3.0 * 1.5 + 0.5  # nominal 1.5 s at 0.5 m/s, 1 m/s^2
    for angle in (math.radians(45), math.radians(-45)):
        _, _, yaw0 = sim.true_pose()
        r = base.turn(angle)
        _, _, yaw1 = sim.true_pose()
        assert r.ok, r
        assert abs((yaw1 - yaw0) - angle) <= ANGLE_TOL_RAD
    ox, oy, oyaw, stamp = base.pose()
    assert abs(ox - 0.5) <= 2 * DIST_TOL_M and abs(oyaw) <= 2 * ANGLE_TOL_RAD
    assert time.monotonic() - stamp < 0.2


def test_backwards_motion(rig) -> None:
    sim, base = rig
    r = base.forward(-0.2)
    assert r.ok and abs(sim.true_pose()[0] + 0.2) <= DIST_TOL_M


def test_over_limit_is_clipped_and_reported(rig) -> None:
    sim, base = rig
    base.safety.limits = base.limits = base.limits.with_(max_distance_m=0.3)
    r = base.forward(1.0)
    assert not r.ok and r.reason == "limit" and r.clipped
    assert r.requested == 1.0 and r.commanded == pytest.approx(0.3)
    assert abs(sim.true_pose()[0] - 0.3) <= DIST_TOL_M
    assert base.safety.clip_count == 1


def test_stop_latches_until_reset(rig) -> None:
    sim, base = rig
    base.stop()
    r = base.forward(0.2)
    assert not r.ok and r.reason == "latched" and "stopped" in r.detail
    time.sleep(0.3)
    assert abs(sim.true_pose()[0]) < 1e-6
    base.reset()
    assert base.forward(0.1).ok


def test_new_command_preempts_running_motion() -> None:
    with AgilexSimFirmware(channel=f"motion-{next(_ids)}") as sim:
        with open_base("agilex", channel=sim.channel, interface="virtual", limits="test") as base:
            results = {}
            t = threading.Thread(target=lambda: results.setdefault("first", base.forward(1.5)))
            t.start()
            time.sleep(0.8)
            second = base.turn(math.radians(20))
            t.join(timeout=5)
            assert results["first"].reason == "preempted" and not results["first"].ok
            assert 0.05 < results["first"].achieved < 1.0
            assert second.ok


def test_bad_arguments_raise_clear_errors() -> None:
    with AgilexSimFirmware(channel=f"motion-{next(_ids)}") as sim:
        with open_base("agilex", channel=sim.channel, interface="virtual", limits="test") as base:
            with pytest.raises(BridgeConfigError, match="finite"):
                base.forward(float("nan"))
            with pytest.raises(BridgeConfigError, match="finite"):
                base.turn(float("inf"))
    with pytest.raises(BridgeConfigError, match="unknown base backend"):
        open_base("roomba")
    with pytest.raises(BridgeConfigError, match="unknown base limits"):
        get_base_limits("warp")
    with pytest.raises(BridgeConfigError, match="max_linear_mps"):
        BaseLimits("bad", -1.0, 1.0, 1.0, 1.0)
    with pytest.raises(BridgeConfigError, match="interface"):
        open_base("agilex", channel="x", interface="pcan")
    with pytest.raises(BridgeError, match="not started"):
        open_base("agilex", channel="unused", interface="virtual", limits="test", start=False).forward(0.1)
    assert BridgeError.user_facing is True
