"""A sample of the project's user errors, each triggered by a real bad input: the message names the thing that is
wrong AND says what to do (the fix is asserted by its words, not just that an error was raised)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from firmware_bridge.errors import BridgeConfigError
from firmware_bridge.limits import get_base_limits
from runtime.config.robot import ROBOTS_DIR, load_robot_config
from runtime.errors import Dynam3DError
from runtime.frames.calibration import Calibration
from runtime.poses.pose_file import PoseFileOptions, load_pose_history
from runtime.poses.poses import read_pose_file
from runtime.sources.mcap_recording import McapRecording
from runtime.sources.tum import TumFolder
from tests.conftest import DATA


def _robot_with(tmp_path: Path, text: str) -> Path:
    """sim.toml plus `text`; a table `text` opens that sim.toml already has gets the keys inside it instead."""
    p = tmp_path / "robot.toml"
    base = (ROBOTS_DIR / "sim.toml").read_text()
    header, _, keys = text.strip().partition("\n")
    if header.startswith("[") and f"\n{header}\n" in f"\n{base}":
        base = f"\n{base}".replace(f"\n{header}\n", f"\n{header}\n{keys}\n", 1).lstrip("\n")
        text = ""
    p.write_text(base + text)
    return p


def _tum(tmp_path: Path) -> Path:
    root = tmp_path / "tum"
    shutil.copytree(DATA / "static", root)
    return root


def _raise(fn) -> str:
    with pytest.raises((Dynam3DError, BridgeConfigError)) as err:
        fn()
    return " ".join(str(err.value).split())


def test_robot_file_values_say_to_correct_them_in_the_file(tmp_path: Path) -> None:
    p = _robot_with(tmp_path, "\n[loop]\ncompat = 'papr'\n")
    msg = _raise(lambda: load_robot_config(p))
    assert str(p) in msg and "compat" in msg and "correct it in the robot file" in msg
    p = _robot_with(tmp_path, "\n[safety]\nstop_zone_mm = 3\n")
    msg = _raise(lambda: load_robot_config(p))
    assert "stop_zone_mm" in msg and "remove them or fix the spelling" in msg
    p.write_text("name = [\n")
    assert "fix the line it names" in _raise(lambda: load_robot_config(p))


def test_tum_index_and_images_say_what_to_do(tmp_path: Path) -> None:
    root = _tum(tmp_path)
    (root / "rgb.txt").write_text("# nothing\n")
    msg = _raise(lambda: TumFolder(root))
    assert "rgb.txt" in msg and "list one 'timestamp rgb/NAME.png' line per image" in msg
    root = _tum(tmp_path / "b")
    lines = (root / "rgb.txt").read_text().splitlines()
    i = next(k for k, x in enumerate(lines) if x and not x.startswith("#"))
    lines[i] = lines[i].split()[0]  # the file name dropped
    (root / "rgb.txt").write_text("\n".join(lines) + "\n")
    msg = _raise(lambda: TumFolder(root))
    assert f"rgb.txt:{i + 1}:" in msg and "correct or remove the line" in msg
    root = _tum(tmp_path / "c")
    first = sorted((root / "rgb").iterdir())[0]
    first.unlink()
    msg = _raise(lambda: TumFolder(root).frame(0))
    assert first.name in msg and "restore the file or remove its line from the index" in msg


def test_pose_files_say_what_to_do(tmp_path: Path) -> None:
    empty = tmp_path / "poses.txt"
    empty.write_text("# t tx ty tz qx qy qz qw\n")
    msg = _raise(lambda: load_pose_history(PoseFileOptions(path=empty)))
    assert "poses.txt" in msg and "write one 't tx ty tz qx qy qz qw' line per pose" in msg
    bad = tmp_path / "bad.txt"
    bad.write_text("1.0 0 0 0 0 0 0\n")  # 7 fields
    msg = _raise(lambda: read_pose_file(bad))
    assert "bad.txt:1:" in msg and "correct or remove the line" in msg
    assert "check the path" in _raise(lambda: read_pose_file(tmp_path / "none.txt"))


def test_recordings_and_calibration_say_what_to_do(tmp_path: Path) -> None:
    msg = _raise(lambda: McapRecording(tmp_path / "none.mcap"))
    assert "none.mcap" in msg and "check the path" in msg
    root = _tum(tmp_path)
    cal = json.loads((root / "calibration.json").read_text())
    del cal["K"]
    (root / "calibration.json").write_text(json.dumps(cal))
    msg = _raise(lambda: Calibration.load(root / "calibration.json"))
    assert "'K'" in msg and "write it again with `dynam3d calibration write`" in msg


def test_base_limits_say_which_key_to_change() -> None:
    limits = get_base_limits("scout_mini")
    msg = _raise(lambda: limits.with_(min_linear_mps=limits.max_linear_mps))
    assert "min_linear_mps must be below max_linear_mps" in msg and "lower min_linear_mps" in msg
    msg = _raise(lambda: limits.with_(heading_source="compass"))
    assert "heading_source" in msg and "set heading_source to one of them" in msg
