"""Safety by default: a live camera needs an explicit instruction, a real base an explicit arming before its first
motion, and `dynam3d demo` stays in the sim."""

from __future__ import annotations

import io
import itertools
import os

import pytest

from firmware_bridge.factory import open_base
from firmware_bridge.sim.agilex import AgilexSimFirmware
from runtime.config.robot import ROBOTS_DIR
from runtime.errors import ConfigError
from runtime.loop.arming import ArmedBase, ask_on_terminal, check_can_arm
from tests.test_loop_cli import _cli

_ids = itertools.count()


def test_live_run_without_instruction_is_a_usage_error(tmp_path) -> None:
    runs = tmp_path / "runs"
    out = _cli("run", "--build", "build/test-cache/tiny-fp32", "--robot", "scout_mini_d435i", "--runs-dir", str(runs))
    assert out.returncode == 2, out.stderr
    assert "--instruction" in out.stderr and "usage: dynam3d run" in out.stderr and "Traceback" not in out.stderr
    assert not runs.exists()
    out = _cli("profile", "--build", "build/test-cache/tiny-fp32", "--robot", "scout_mini_d435i")
    assert out.returncode == 2 and "--instruction" in out.stderr


def test_live_run_without_arming_or_terminal_is_refused_before_anything_opens(tmp_path) -> None:
    runs = tmp_path / "runs"
    out = _cli("run", "--build", "build/test-cache/tiny-fp32", "--robot", "scout_mini_d435i", "--instruction",
               "go to the door", "--runs-dir", str(runs))
    assert out.returncode == 1, out.stderr
    assert "not armed" in out.stderr and "--arm" in out.stderr and "arm_at_start" in out.stderr
    assert not runs.exists()


@pytest.mark.parametrize("extra", [["--source", "realsense"], ["--source", "tests/data/static"],
                                   ["--robot", "scout_mini_d435i"]])
def test_demo_outside_the_sim_is_a_usage_error_naming_run(extra, tmp_path) -> None:
    runs = tmp_path / "runs"
    out = _cli("demo", *extra, "--runs-dir", str(runs))
    assert out.returncode == 2, out.stderr
    assert "sim only" in out.stderr and "dynam3d run" in out.stderr and "Traceback" not in out.stderr
    assert not runs.exists()


def test_check_can_arm_needs_an_arming_or_a_terminal() -> None:
    check_can_arm(True, stdin=io.StringIO(""))
    with pytest.raises(ConfigError, match="--arm"):
        check_can_arm(False, stdin=io.StringIO(""))
    master, slave = os.openpty()
    try:
        with os.fdopen(slave, "r", closefd=False) as tty:
            check_can_arm(False, stdin=tty)  # a terminal: the first motion will ask
    finally:
        os.close(master)
        os.close(slave)


@pytest.fixture()
def rig():
    sim = AgilexSimFirmware(channel=f"arming-{next(_ids)}", track_m=0.5).start()
    base = open_base("agilex", channel=sim.channel, interface="virtual", limits="test")
    yield sim, base
    base.close()
    sim.stop()


def test_first_motion_waits_for_the_arming_and_refusal_moves_nothing(rig) -> None:
    sim, base = rig
    asked = []
    refused = ArmedBase(base, armed=False, ask=lambda: asked.append(1) or False)
    with pytest.raises(ConfigError, match="not armed"):
        refused.forward(0.2)
    assert asked == [1] and abs(sim.true_pose()[0]) < 1e-3
    armed = ArmedBase(base, armed=False, ask=lambda: asked.append(2) or True)
    assert armed.forward(0.2).ok and armed.turn(0.3).ok
    assert asked == [1, 2]  # asked once, at the first motion
    assert sim.true_pose()[0] == pytest.approx(0.2, abs=0.01)
    assert armed.status() is not None  # everything else passes through


def test_enter_on_a_terminal_arms_and_a_stop_ends_the_wait() -> None:
    master, slave = os.openpty()
    try:
        with os.fdopen(slave, "r", closefd=False) as tty:
            os.write(master, b"\n")
            assert ask_on_terminal(stdin=tty, out=io.StringIO()) is True
            with pytest.raises(KeyboardInterrupt):
                ask_on_terminal(stdin=tty, out=io.StringIO(), stop_requested=lambda: True)
    finally:
        os.close(master)
        os.close(slave)


def test_robot_file_setting_arms_and_is_validated(tmp_path) -> None:
    from runtime.config.robot import load_robot_config

    text = (ROBOTS_DIR / "scout_mini_d435i.toml").read_text()
    good = tmp_path / "armed.toml"
    good.write_text(text.replace('channel = "can0"', 'channel = "can0"\narm_at_start = true'))
    assert load_robot_config(good).base.arm_at_start is True
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('channel = "can0"', 'channel = "can0"\narm_at_start = "yes"'))
    with pytest.raises(ConfigError, match=r"\[base\] arm_at_start"):
        load_robot_config(bad)


def test_live_mount_check_uses_the_opened_cameras_intrinsics(tmp_path, real_d435_bag) -> None:
    # the real D435 recording stands in for the opened camera: its K comes from the device, not from the robot file
    from runtime.config.robot import load_robot_config
    from runtime.loop.app import _check_live_mount
    from runtime.sources.realsense_file import RealSenseFile

    with RealSenseFile(real_d435_bag) as camera:
        report = _check_live_mount(load_robot_config("scout_mini_d435i"), camera)
        assert report is not None and report.accepted and 0.5 < report.blind_zone_m < 2.0
        level = tmp_path / "level.toml"
        level.write_text((ROBOTS_DIR / "scout_mini_d435i.toml").read_text().replace("[0.0, 0.25, 0.0]",
                                                                                    "[0.0, 0.0, 0.0]"))
        with pytest.raises(ConfigError, match="camera's own intrinsics"):
            _check_live_mount(load_robot_config(level), camera)
