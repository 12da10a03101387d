"""Non-finite and degenerate numbers are refused where they are read, naming the file (and line or key)."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import numpy as np
import pytest

from runtime import cli
from runtime.errors import EXIT_ERROR, EXIT_OK, EXIT_USAGE, FrameError, PoseError, RecordingError
from runtime.frames.calibration import Calibration
from runtime.poses.poses import read_pose_file
from runtime.sources import ros2_msgs
from runtime.sources.mcap_recording import CAM_POSE_TOPIC, McapRecording, McapWriter
from runtime.sources.tum import TumFolder
from tests.conftest import DATA


@pytest.fixture()
def tum(tmp_path) -> Path:
    root = tmp_path / "static"
    shutil.copytree(DATA / "static", root)
    return root


def _snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _edit_calibration(root: Path, **changes) -> None:
    path = root / "calibration.json"
    d = json.loads(path.read_text())
    for key, value in changes.items():
        if key in ("fx", "fy", "cx", "cy"):
            r, c = {"fx": (0, 0), "fy": (1, 1), "cx": (0, 2), "cy": (1, 2)}[key]
            d["K"][r][c] = value
        else:
            d[key] = value
    path.write_text(json.dumps(d))  # json writes NaN / Infinity literals, as many tools do


@pytest.mark.parametrize("changes, needle", [
    ({"fx": 0.0}, "focal lengths must be > 0"),
    ({"fy": float("nan")}, "non-finite"),
    ({"cx": float("inf")}, "non-finite"),
    ({"cx": 5000.0}, "principal point"),
    ({"width": 320.5}, "width must be a whole number"),
    ({"height": True}, "height must be a whole number"),
    ({"depth_scale_m": 5000}, "looks like units per metre"),
    ({"depth_scale_m": float("nan")}, "depth_scale_m must be finite"),
    ({"depth_scale_m": 0}, "depth_scale_m must be metres per raw unit"),
    ({"fps": float("inf")}, "fps must be finite"),
    ({"K": [[1, 2], [3, 4]]}, "K must be 3x3"),
    ({"T_base_cam": "abc"}, "T_base_cam"),
])
def test_bad_calibration_numbers(tum, changes, needle, capsys):
    _edit_calibration(tum, **changes)
    before = _snapshot(tum)
    with pytest.raises(RecordingError, match="calibration.json") as exc:
        TumFolder(tum)
    assert needle in str(exc.value)
    assert cli.main(["replay", str(tum)]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err and "fx=nan" not in err
    assert _snapshot(tum) == before


@pytest.mark.parametrize("line, needle", [
    ("1.0 nan 0 0 0 0 0 1", "translation"),
    ("1.0 0 inf 0 0 0 0 1", "translation"),
    ("1.0 0 0 0 0 0 0 0", "length 0"),
    ("1.0 0 0 0 nan 0 0 1", "quaternion"),
    ("inf 0 0 0 0 0 0 1", "not finite"),
    ("nan 0 0 0 0 0 0 1", "t tx ty tz"),
])
def test_bad_pose_lines_name_file_and_line(tmp_path, line, needle):
    path = tmp_path / "groundtruth.txt"
    path.write_text("# t tx ty tz qx qy qz qw\n0.5 0 0 0 0 0 0 1\n" + line + "\n")
    with pytest.raises(PoseError, match=r"groundtruth\.txt:3: ") as exc:
        read_pose_file(path)
    assert needle in str(exc.value)


def test_bad_pose_in_a_tum_folder_refused_at_open(tum, capsys):
    lines = (tum / "groundtruth.txt").read_text().splitlines()
    k = next(i for i, x in enumerate(lines) if not x.startswith("#")) + 2
    parts = lines[k].split()
    lines[k] = " ".join(parts[:4] + ["0", "0", "0", "0"])
    (tum / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    assert cli.main(["replay", str(tum)]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert f"groundtruth.txt:{k + 1}:" in err and "quaternion" in err and "Traceback" not in err


@pytest.mark.parametrize("stamp", ["inf", "-inf", "nan", "1e400x"])
def test_non_finite_index_stamps(tum, stamp):
    lines = (tum / "rgb.txt").read_text().splitlines()
    k = next(i for i, x in enumerate(lines) if not x.startswith("#"))
    lines[k] = f"{stamp} {lines[k].split()[1]}"
    (tum / "rgb.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordingError, match=rf"rgb\.txt:{k + 1}: "):
        TumFolder(tum)


def test_zero_quaternion_in_an_mcap_is_a_frame_error(tmp_path):
    src = TumFolder(DATA / "static")
    path = tmp_path / "q0.mcap"
    frame = src.frame(0)
    frame.T_world_cam = None
    with McapWriter(path) as w:
        w.write_frame(frame)
        ns = int(round(frame.stamp_s * 1e9))
        w._put(CAM_POSE_TOPIC, "geometry_msgs/msg/PoseStamped", ns,
               ros2_msgs.encode_pose_stamped(ns, "world", np.zeros(3), np.zeros(4)))
    with pytest.raises(FrameError, match=r"q0\.mcap .*/camera/pose: quaternion .* length 0"):
        McapRecording(path).read()


def test_masks_without_index_warn(tum, caplog):
    (tum / "mask.txt").unlink()
    with caplog.at_level(logging.WARNING):
        TumFolder(tum)
    assert "mask/ folder but no mask.txt" in caplog.text


def test_calibration_write_round_trips(tmp_path, capsys):
    folder = tmp_path / "tum"
    folder.mkdir()
    argv = ["calibration", "write", str(folder), "--fx", "615.2", "--fy", "615.9", "--cx", "320.1", "--cy", "240.3",
            "--width", "640", "--height", "480", "--depth-scale-m", "0.001"]
    assert cli.main(argv) == EXIT_OK
    cal = Calibration.load(folder / "calibration.json")
    assert cal.K[0, 0] == 615.2 and cal.K[1, 2] == 240.3 and cal.width == 640 and cal.depth_scale_m == 0.001
    before = (folder / "calibration.json").read_bytes()
    assert cli.main(argv) == EXIT_ERROR, "an existing file needs --force"
    assert "--force" in capsys.readouterr().err
    bad = argv[:-1] + ["5000"]
    assert cli.main(bad + ["--force"]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert "looks like units per metre" in err and "0.0002" in err
    assert (folder / "calibration.json").read_bytes() == before
    assert list(folder.iterdir()) == [folder / "calibration.json"], "no temporary file left"


def test_calibration_write_usage_errors(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["calibration", "write", str(tmp_path), "--fx", "0", "--fy", "1", "--cx", "1", "--cy", "1",
                  "--width", "4", "--height", "4", "--depth-scale-m", "0.001"])
    assert exc.value.code == EXIT_USAGE and "--fx" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
