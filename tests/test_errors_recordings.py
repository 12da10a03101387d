"""Damaged and empty recordings: a project error naming the file (never OSError or ZstdError), an unfinished MCAP
read as far as it is readable with a warning, empty results refused, nothing written on failure."""

from __future__ import annotations

import logging
import random
import shutil
from pathlib import Path

import numpy as np
import pytest

from runtime import cli
from runtime.errors import EXIT_ERROR, EXIT_OK, Dynam3DError, RecordingError
from runtime.sources import ros2_msgs
from runtime.sources.mcap_recording import CAM_POSE_TOPIC, RGB_TOPIC, McapRecording, McapWriter
from runtime.sources.tum import TumFolder
from tests.conftest import DATA


@pytest.fixture(scope="module")
def small_mcap(tmp_path_factory) -> Path:
    """12 fixture frames in small chunks (several chunks, like a long recording)."""
    path = tmp_path_factory.mktemp("mcap") / "static.mcap"
    src = TumFolder(DATA / "static")
    with McapWriter(path, T_base_cam=src.calibration.T_base_cam, chunk_size=64 * 1024) as w:
        for i in range(12):
            w.write_frame(src.frame(i))
    return path


def _read_all(path: Path) -> int:
    with McapRecording(path) as rec:
        return sum(1 for _ in rec)


def test_cut_at_any_offset_is_a_recording_error_or_a_partial_read(small_mcap, tmp_path, caplog):
    data = small_mcap.read_bytes()
    rng = random.Random(16)
    partial = 0
    for cut in sorted(rng.sample(range(1, len(data)), 25)) + [8, 9, len(data) - 1]:
        bad = tmp_path / "cut.mcap"
        bad.write_bytes(data[:cut])
        caplog.clear()
        try:
            n = _read_all(bad)
        except RecordingError as exc:
            assert str(bad) in str(exc)
            continue
        assert 0 < n <= 12
        assert "no summary" in caplog.text and "lost" in caplog.text, "a partial read says what was lost"
        partial += 1
    assert partial > 10, "a recording cut after some chunks is read as far as it is readable"


def test_flipped_bytes_are_a_project_error(small_mcap, tmp_path):
    data = small_mcap.read_bytes()
    rng = random.Random(7)
    errors = 0
    for _ in range(30):
        d = bytearray(data)
        for _ in range(rng.randint(1, 6)):
            i = rng.randrange(len(d))
            d[i] ^= 1 << rng.randrange(8)
        bad = tmp_path / "flip.mcap"
        bad.write_bytes(bytes(d))
        try:
            _read_all(bad)
        except Dynam3DError as exc:  # the property: a project error naming the file, never OSError/ZstdError
            assert str(bad) in str(exc)
            errors += 1
    assert errors > 15, "flips in chunk data are caught by the chunk CRC"


def test_replay_of_an_unfinished_recording_reads_what_is_there(small_mcap, tmp_path, capsys):
    bad = tmp_path / "killed.mcap"
    bad.write_bytes(small_mcap.read_bytes()[: int(small_mcap.stat().st_size * 0.7)])
    before = bad.read_bytes()
    assert cli.main(["replay", str(bad), "--min-valid-depth", "0"]) == EXIT_OK
    out = capsys.readouterr()
    n = int(out.out.strip().splitlines()[-1].split()[0])
    assert 0 < n < 12 and "no summary" in out.err
    assert bad.read_bytes() == before


def _write_partial(path: Path, topics: str) -> None:
    """An MCAP with frame stamps that carry only poses, or colour without depth."""
    with McapWriter(path) as w:
        for k in range(3):
            ns = 1_000_000_000 + k * 100_000_000
            if topics == "poses":
                w._put(CAM_POSE_TOPIC, "geometry_msgs/msg/PoseStamped", ns,
                       ros2_msgs.encode_pose_stamped(ns, "world", np.zeros(3), np.array([0, 0, 0, 1.0])))
            else:
                w._put(RGB_TOPIC, "sensor_msgs/msg/Image", ns,
                       ros2_msgs.encode_image(ns, "cam", np.zeros((4, 4, 3), np.uint8), "rgb8"))


@pytest.mark.parametrize("topics, names", [("poses", "pose"), ("colour", "color")])
def test_empty_results_are_errors_not_zero_frames(tmp_path, capsys, topics, names):
    path = tmp_path / f"{topics}.mcap"
    _write_partial(path, topics)
    assert cli.main(["replay", str(path)]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert "holds no complete frame" in err and names in err and str(path) in err
    out = tmp_path / "tum"
    assert cli.main(["export-tum", str(path), "--out", str(out)]) == EXIT_ERROR
    assert not out.exists(), "a failed export writes nothing"


def test_a_folder_where_an_mcap_is_expected(tmp_path, capsys):
    folder = tmp_path / "rec.mcap"
    folder.mkdir()
    assert cli.main(["export-tum", str(folder), "--out", str(tmp_path / "o")]) == EXIT_ERROR
    assert "is a folder" in capsys.readouterr().err


def test_record_from_a_bad_source_leaves_no_file(tmp_path, capsys):
    src = tmp_path / "tum"
    shutil.copytree(DATA / "static", src)
    first_depth = sorted((src / "depth").iterdir())[0]
    first_depth.write_bytes(b"not a png")
    out = tmp_path / "rec.mcap"
    assert cli.main(["record", "--source", str(src), "--out", str(out)]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert first_depth.name in err and "Traceback" not in err
    assert not out.exists() and list(tmp_path.glob("*.mcap")) == []


def test_record_out_is_a_folder(tmp_path, capsys):
    assert cli.main(["record", "--source", str(DATA / "static"), "--out", str(tmp_path)]) == EXIT_ERROR
    assert "--out" in capsys.readouterr().err


def test_unfinished_recording_warning_is_logged_once(small_mcap, tmp_path, caplog):
    bad = tmp_path / "killed.mcap"
    bad.write_bytes(small_mcap.read_bytes()[: small_mcap.stat().st_size // 2])
    with caplog.at_level(logging.WARNING):
        _read_all(bad)
    assert caplog.text.count("no summary") == 1
