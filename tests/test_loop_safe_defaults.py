"""Safe defaults of the commands that can move a base: the mount check at start, `profile` as a dry run, invalid
depth ends the episode, the run folder is written when a step raises."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import firmware_bridge.factory
from runtime import cli
from runtime.config.robot import ROBOTS_DIR, load_robot_config
from runtime.errors import ConfigError
from runtime.frames import Frame
from runtime.loop.navigator import Navigator
from runtime.safety.gate import ObstacleGate
from runtime.safety.mount_check import blind_zone_m, check_mount
from runtime.sources import FrameSource
from tests.test_loop_cli import _cli


def _level_robot(tmp_path: Path, accept: bool = False) -> Path:
    text = (ROBOTS_DIR / "sim.toml").read_text().replace("rpy_rad = [0.0, 0.25, 0.0]", "rpy_rad = [0.0, 0.0, 0.0]")
    if accept:
        text = text.replace("[safety]\n", "[safety]\naccept_blind_zone = true\n")
        assert "accept_blind_zone = true" in text
    path = tmp_path / "level.toml"
    path.write_text(text)
    return path


def test_level_camera_robot_file_is_refused_at_start(tiny_build, tmp_path) -> None:
    robot = _level_robot(tmp_path)
    before = robot.read_text()
    runs = tmp_path / "runs"
    out = _cli("run", "--build", str(tiny_build), "--source", "sim", "--robot", str(robot), "--runs-dir", str(runs))
    assert out.returncode == 1, out.stderr[-2000:]
    assert str(robot) in out.stderr and "[extrinsic] rpy_rad" in out.stderr and "accept_blind_zone" in out.stderr
    assert "Traceback" not in out.stderr
    assert not runs.exists() and robot.read_text() == before


def test_mount_check_numbers_and_the_explicit_acceptance(tmp_path) -> None:
    pitched = load_robot_config("scout_mini_d435i")
    level = load_robot_config(_level_robot(tmp_path))
    k = pitched.camera.nominal_K()
    # level at 1.25 m, 21.3 deg half vertical FOV: floor from 1.25 / tan(21.3 deg) = 3.2 m ahead of the camera
    expected = 1.25 / math.tan(math.atan(239.5 / 615.0)) - pitched.body.front_m
    assert blind_zone_m(level.extrinsic.T_base_cam(), k, 640, 480, level.body) == pytest.approx(expected, abs=0.02)
    assert blind_zone_m(pitched.extrinsic.T_base_cam(), k, 640, 480, pitched.body) < pitched.safety.max_blind_zone_m
    with pytest.raises(ConfigError, match="max_blind_zone_m"):
        check_mount(level.extrinsic.T_base_cam(), k, 640, 480, level.body, level.safety, level.path)
    accepted = load_robot_config(_level_robot(tmp_path, accept=True))
    report = check_mount(accepted.extrinsic.T_base_cam(), k, 640, 480, accepted.body, accepted.safety)
    assert report.accepted and report.blind_zone_m > accepted.safety.max_blind_zone_m


def test_profile_without_move_never_opens_the_base(tiny_build, tmp_path, monkeypatch) -> None:
    def refuse(*args, **kwargs):
        raise AssertionError("profile opened the base without --move")

    monkeypatch.setattr(firmware_bridge.factory, "open_base", refuse)
    runs = tmp_path / "runs"
    code = cli.main(["profile", "--build", str(tiny_build), "--source", "sim", "--steps", "1", "--runs-dir",
                     str(runs), "--no-record"])
    assert code == 0
    (run,) = list(runs.iterdir())
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] == "complete" and summary["mode"] == "profile" and summary["steps"] == 2


def test_a_step_that_raises_still_writes_the_run_folder(tiny_build, tmp_path, monkeypatch) -> None:
    real_step = Navigator.step

    def failing_step(self, frame, index):
        if index == 0:
            raise RuntimeError("perception blew up")
        return real_step(self, frame, index)

    monkeypatch.setattr(Navigator, "step", failing_step)
    runs = tmp_path / "runs"
    rc = cli.main(["run", "--build", str(tiny_build), "--source", "sim", "--max-steps", "3", "--dry-run",
                   "--runs-dir", str(runs), "--no-record"])
    assert rc == 3  # a bug, not a user error: the CLI prints the traceback and exits 3 (README, exit codes)
    (run,) = list(runs.iterdir())
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] == "incomplete" and "perception blew up" in summary["ended_by"]
    assert summary["steps"] == 0 and (run / "memory.d3m").exists() and (run / "profile.json").exists()


class NoDepth(FrameSource):
    """A camera whose depth stream delivers only zeros (a covered or failed depth sensor)."""

    def __init__(self) -> None:
        self.reads = 0

    def read(self, timeout_s: float = 1.0) -> Frame:
        self.reads += 1
        return Frame(np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64), np.float32), np.eye(3), self.reads * 0.1,
                     0.001, T_world_cam=np.eye(4), T_world_base=np.eye(4), index=self.reads)


def test_consecutive_invalid_depth_frames_end_the_episode() -> None:
    source = NoDepth()
    nav = Navigator(source, None, None, None, ObstacleGate(np.eye(4)), "go", max_invalid_depth_frames=10)
    result = nav.run(max_steps=5)
    assert result.ended_by == "halted:depth_invalid" and result.exit_code == 1
    assert source.reads == 10 and result.steps == []
