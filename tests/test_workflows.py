"""The documented workflows end to end on the tiny build: pre-exploration (`explore` then `run --memory` with the
Scout robot file) and a RealSense `.bag` joined to a pose file for replay, explore and run."""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import pytest

from runtime import cli
from runtime.errors import EXIT_ERROR, EXIT_OK
from runtime.memory import Memory, MemoryConfig
from runtime.memory.persist import read_header
from tests import test_memory_support as support
from tests.conftest import DATA


def _summary(runs: Path) -> dict:
    (run,) = [p for p in runs.iterdir() if p.is_dir()]
    return json.loads((run / "summary.json").read_text())


def test_pre_exploration_then_run_with_the_scout_file(tiny_build, tmp_path):
    saved = tmp_path / "map.d3m"
    assert cli.main(["explore", str(DATA / "static"), "--save", str(saved), "--build", str(tiny_build),
                     "--max-frames", "4"]) == EXIT_OK
    frames = read_header(saved)["summary"]["frames"]
    assert frames == 4
    before = saved.read_bytes()
    runs = tmp_path / "runs"
    assert cli.main(["run", "--build", str(tiny_build), "--robot", "scout_mini_d435i", "--memory", str(saved),
                     "--source", str(DATA / "static"), "--dry-run", "--max-steps", "2", "--runs-dir", str(runs),
                     "--no-record"]) == EXIT_OK
    (run,) = [p for p in runs.iterdir() if p.is_dir()]
    assert read_header(run / "memory.d3m")["summary"]["frames"] > frames, "the run started from the explored map"
    assert saved.read_bytes() == before, "without --keep-memory the map is not written back"


def test_a_map_larger_than_the_run_bound_is_evicted_on_load(tmp_path, caplog):
    mem = Memory(support.OracleNetworks(16), "paper", MemoryConfig(feature_dim=16))
    for i in range(4):
        frame = support.make_frame(support.room_boxes(),
                                   support.pose_looking(0.2 * i, 0, 1.0, yaw=math.pi / 2 * i, pitch_down=0.3), i)
        labels = support.cell_labels(frame)
        mem.update(frame, support.onehot_features(labels, 16), labels)
    path = mem.save(tmp_path / "map.d3m")
    cap = 600
    assert mem.store.n_alive > cap
    bounded = Memory(support.OracleNetworks(16), "paper", MemoryConfig(feature_dim=16, max_points=cap,
                                                                      max_points_per_encoding=64))
    with caplog.at_level(logging.WARNING):
        bounded.load(path)
    assert bounded.store.n_alive == cap and "evicted" in caplog.text and "max_points" in caplog.text


def test_fingerprint_mismatch_names_the_key(tmp_path):
    from runtime.memory.persist import MemoryFileError

    mem = Memory(support.OracleNetworks(16), "paper", MemoryConfig(feature_dim=16))
    path = mem.save(tmp_path / "m.d3m")
    with pytest.raises(MemoryFileError, match=r"different config \(zone_size_m: the map has 2.0, this run 3.0\)"):
        Memory(support.OracleNetworks(16), "paper", MemoryConfig(feature_dim=16, zone_size_m=3.0)).load(path)


def _trajectory_for(bag: Path, tmp_path: Path) -> Path:
    """A TUM camera trajectory covering the bag's frame stamps (a straight line, level camera)."""
    from runtime.sources.realsense_file import RealSenseFile

    with RealSenseFile(bag) as src:
        stamps = [f.stamp_s for f in src]
    traj = tmp_path / "trajectory.txt"
    # camera looking along +x of the world, 1.25 m up: optical z forward = world x (rotation about the axes)
    q = (0.5, -0.5, 0.5, -0.5)
    lines = [f"{t:.9f} {0.1 * k:.3f} 0 1.25 {q[0]} {q[1]} {q[2]} {q[3]}"
             for k, t in enumerate((stamps[0] - 1.0, stamps[-1] + 1.0))]
    traj.write_text("# t tx ty tz qx qy qz qw\n" + "\n".join(lines) + "\n")
    return traj


def test_bag_with_a_pose_file_replays_explores_and_runs(real_d435_bag, tiny_build, tmp_path, capsys):
    traj = _trajectory_for(real_d435_bag, tmp_path)
    assert cli.main(["replay", str(real_d435_bag)]) == EXIT_OK
    assert " no-pose" in capsys.readouterr().out
    assert cli.main(["replay", str(real_d435_bag), "--poses", str(traj)]) == EXIT_OK
    out = capsys.readouterr().out
    assert " pose" in out and "no-pose" not in out
    saved = tmp_path / "bag.d3m"
    assert cli.main(["explore", str(real_d435_bag), "--poses", str(traj), "--save", str(saved), "--build",
                     str(tiny_build)]) == EXIT_OK
    assert read_header(saved)["summary"]["points"] > 0
    runs = tmp_path / "runs"
    assert cli.main(["run", "--build", str(tiny_build), "--robot", "scout_mini_d435i", "--source",
                     str(real_d435_bag), "--poses", str(traj), "--dry-run", "--max-steps", "1", "--runs-dir",
                     str(runs), "--no-record"]) == EXIT_OK
    assert "no pose" not in json.dumps(_summary(runs))


def test_a_pose_file_that_does_not_cover_the_frames(real_d435_bag, tmp_path, capsys):
    traj = tmp_path / "early.txt"
    traj.write_text("0.0 0 0 0 0 0 0 1\n1.0 0 0 0 0 0 0 1\n")
    assert cli.main(["replay", str(real_d435_bag), "--poses", str(traj)]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert "early.txt" in err and "never extrapolated" in err and "Traceback" not in err


def test_base_poses_without_a_mounting_are_refused(real_d435_bag, tmp_path, capsys):
    traj = tmp_path / "odom.txt"
    traj.write_text("0.0 0 0 0 0 0 0 1\n1e6 0 0 0 0 0 0 1\n")
    assert cli.main(["replay", str(real_d435_bag), "--poses", str(traj), "--poses-frame", "base"]) == EXIT_ERROR
    assert "T_base_cam" in capsys.readouterr().err


def test_explore_on_a_full_disk_keeps_the_previous_map(tiny_build, tmp_path, monkeypatch, capsys):
    import errno
    import os

    from runtime import atomic_io

    saved = tmp_path / "map.d3m"
    args = ["explore", str(DATA / "static"), "--save", str(saved), "--build", str(tiny_build), "--max-frames", "2"]
    assert cli.main(args) == EXIT_OK
    before = saved.read_bytes()

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(atomic_io.os, "fsync", full)
    assert cli.main(args[:-1] + ["3", "--force"]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert str(saved) in err and "MB" in err and "Traceback" not in err
    assert saved.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["map.d3m"]


def test_explore_save_is_a_folder_fails_before_reading(tiny_build, tmp_path, capsys):
    folder = tmp_path / "map.d3m"
    folder.mkdir()
    assert cli.main(["explore", str(DATA / "static"), "--save", str(folder), "--build", str(tiny_build)]) == EXIT_ERROR
    assert "is a folder" in capsys.readouterr().err and list(folder.iterdir()) == []


def test_an_mcap_as_pose_file(tmp_path, capsys):
    """The poses of a recorded MCAP placed onto the same frames read from the TUM folder match its own poses."""
    import numpy as np

    from runtime.errors import PoseError
    from runtime.poses.pose_file import PoseFileOptions
    from runtime.sources.open import open_recording
    from runtime.sources.tum import TumFolder

    rec = tmp_path / "odom.mcap"
    assert cli.main(["record", "--source", str(DATA / "static"), "--frames", "6", "--out", str(rec)]) == EXIT_OK
    own = TumFolder(DATA / "static")
    with open_recording(DATA / "static", poses=PoseFileOptions(rec)) as joined:
        for i in range(6):
            frame = joined.read()
            np.testing.assert_allclose(frame.T_world_cam, own.frame(i).T_world_cam, atol=1e-9)
        with pytest.raises(PoseError, match="never extrapolated"):
            joined.read()
