"""Faults: host killed (separate processes over SLCAN), feedback lost, e-stop and RC override, garbage on the wire,
the host deadman, a dead link, a stalled base. Latencies are measured with the shared monotonic clock and asserted
against the issue's bounds (deadman 0.6 s, stale abort 0.3 s)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import can
import pytest

from firmware_bridge.errors import BridgeError, ResetRefused
from firmware_bridge.factory import open_base
from tests.bridge_scenarios import scenarios
from tests.conftest import REPO


def test_killed_host_process_base_stops_within_0_6_s() -> None:
    out = scenarios.kill_host()
    assert out["kill_to_stop_s"] <= 0.6, out
    assert out["last_command_to_stop_s"] >= 0.48, out  # it was the base's own 500 ms timeout that fired
    assert out["linear_mps_after"] == 0.0 and out["timeouts"] == 1


@pytest.mark.parametrize("backend", ["agilex", "kobuki"])
def test_feedback_lost_aborts_within_0_3_s_and_commands_zero(backend: str) -> None:
    out = scenarios.stale_abort(backend)
    assert out["result"].reason == "feedback_stale" and not out["result"].ok
    assert out["abort_s"] <= 0.3, out
    assert out["last_command"] == (0.0, 0.0)
    assert out["true_velocity"] == (0.0, 0.0)


@pytest.mark.parametrize("kind,reason", [("estop", "e-stopped"), ("rc", "rc_override")])
def test_estop_and_rc_override_abort_and_latch_until_reset(kind: str, reason: str) -> None:
    out = scenarios.estop_abort(kind)
    sim, base = out["sim"], out["base"]
    try:
        assert out["result"].reason == reason and not out["result"].ok
        assert out["abort_s"] < 0.3
        assert out["refused"].reason == "latched" and reason in out["refused"].detail
        assert base.status().latched == reason
        x_latched = sim.true_pose()[0]
        if kind == "estop":
            with pytest.raises(ResetRefused, match="e-stop"):
                base.reset()
            sim.inject_estop(False)
        else:
            with pytest.raises(ResetRefused, match="command mode"):
                base.reset()  # the RC transmitter still holds the base
            sim.inject_rc_override(False)
        time.sleep(0.1)
        assert sim.true_pose()[0] == x_latched  # released at the base: still nothing moves (no auto-resume)
        base.reset()
        assert base.forward(0.1).ok
    finally:
        base.close()
        sim.stop()


@pytest.mark.parametrize("backend", ["agilex", "kobuki"])
def test_garbage_on_the_wire_is_counted_and_ignored(backend: str) -> None:
    out = scenarios.garbage_motion(backend)
    assert out["result"].ok and out["turn"].ok
    assert out["forward_err_m"] <= 0.005 and out["turn_err_rad"] <= math.radians(1.0)
    assert out["bad_frames"] >= 20
    if backend == "agilex":
        assert out["unknown_frames"] >= 20


def test_host_deadman_sends_zero_then_goes_silent() -> None:
    sim, base = scenarios.agilex_rig()
    try:
        t0 = time.monotonic()
        base.drive(0.3, 0.0)
        time.sleep(1.0)  # never renewed
        cmds = list(sim.commands)
        moving = [t for t, v, w in cmds if t >= t0 and v != 0.0]
        zeros = [t for t, v, w in cmds if t >= t0 and v == 0.0 and w == 0.0]
        assert moving and zeros
        assert zeros[0] - t0 <= 0.6  # 0.5 s command_timeout_s plus one control period and scheduling
        assert 0.45 <= zeros[0] - t0
        assert len(zeros) <= 6 and cmds[-1][0] - zeros[0] < 0.2  # a few zeros, then silence
        assert base.deadman_trips == 1 and sim.true_velocity() == (0.0, 0.0)
        time.sleep(0.3)
        assert len(sim.commands) == len(cmds)  # silent
    finally:
        base.close()
        sim.stop()


def test_dead_link_reports_link_down_without_spinning() -> None:
    sim, base = scenarios.agilex_rig()
    try:
        import threading

        results = {}
        t = threading.Thread(target=lambda: results.setdefault("r", base.forward(1.0)))
        t.start()
        scenarios._wait_moving(sim)
        base._bus.shutdown()  # the adapter vanishes: sends now raise CanOperationError
        t.join(timeout=3)
        assert results["r"].reason == "link_down" and not results["r"].ok
        time.sleep(0.3)
        assert 1 <= base.health.send_errors <= 3  # reported once, not retried in a loop
        assert base.status().latched == "link_down"
        with pytest.raises(BridgeError, match="latched"):
            base.drive(0.1, 0.0)
    finally:
        base.close()
        sim.stop()


@pytest.mark.parametrize("backend", ["agilex", "kobuki"])
def test_blocked_wheels_abort_as_stalled(backend: str) -> None:
    sim, base = scenarios.rig(backend)
    try:
        sim.set_blocked(True)
        r = base.forward(0.5)
        assert r.reason == "stalled" and not r.ok and r.duration_s < 1.5
        assert abs(r.achieved) < 0.005
    finally:
        base.close()
        sim.stop()


def test_agilex_standby_until_0x421_and_bumper_on_kobuki() -> None:
    from firmware_bridge.agilex import codec
    from firmware_bridge.sim.agilex import AgilexSimFirmware

    with AgilexSimFirmware(channel="faults-standby") as sim:
        bus = can.Bus(interface="virtual", channel="faults-standby")
        try:
            bus.send(codec.motion_command(0.3, 0.0))
            time.sleep(0.1)
            assert sim.ignored_commands == 1 and sim.true_velocity() == (0.0, 0.0)
            bus.send(codec.control_mode_config(codec.MODE_CAN))
            bus.send(codec.motion_command(0.3, 0.0))
            time.sleep(0.1)
            assert sim.true_velocity()[0] == pytest.approx(0.3)
        finally:
            bus.shutdown()
    sim, base = scenarios.kobuki_rig()
    try:
        import threading

        results = {}
        t = threading.Thread(target=lambda: results.setdefault("r", base.forward(1.0)))
        t.start()
        scenarios._wait_moving(sim)
        sim.inject_bumper(0x02)
        t.join(timeout=3)
        assert results["r"].reason == "bumper"
        assert base.forward(0.1).reason == "latched"
    finally:
        base.close()
        sim.stop()


def test_kobuki_sim_as_a_separate_process() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "firmware_bridge.sim.kobuki"], cwd=REPO, text=True,
        stdin=subprocess.PIPE, stdout=subprocess.PIPE,
    )  # fmt: skip
    try:
        port = json.loads(proc.stdout.readline())["channel"]
        with open_base("kobuki", channel=port, limits="test") as base:
            r = base.forward(0.3)
            with pytest.raises(BridgeError, match="exclusive|holds the port"):
                open_base("kobuki", channel=port, limits="test")  # exclusive open: one runtime per base
        proc.stdin.write("state\n")
        proc.stdin.flush()
        state = json.loads(proc.stdout.readline())
        assert r.ok and abs(state["x_m"] - 0.3) <= 0.005
    finally:
        proc.stdin.write("quit\n")
        proc.stdin.flush()
        proc.wait(timeout=5)
