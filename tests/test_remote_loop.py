"""`dynam3d serve` and `dynam3d profile|run --remote` as two processes on 127.0.0.1 with the tiny build."""

from __future__ import annotations

import json
import subprocess

from runtime.memory.persist import read_header
from tests.conftest import REPO
from tests.remote_procs import ServeProcess, free_port, robot_cmd, robot_file, run_robot, the_run


def test_robot_and_server_split_a_run_over_loopback(tiny_build, tmp_path) -> None:
    port = free_port()
    robot = robot_file(tmp_path, "r1")
    with ServeProcess(tiny_build, port, tmp_path / "mem") as server:
        out = run_robot(server.endpoint, robot, tmp_path / "runs", steps=3)
    assert out.returncode == 0, out.stderr[-3000:]
    run, summary = the_run(tmp_path / "runs")
    assert summary["ended_by"] == "step_limit" and summary["steps"] == 4
    assert summary["memory"]["frames"] == 4, "the summary reports the server's memory"
    assert (run / "recording.mcap").stat().st_size > 0 and not (run / "memory.d3m").exists()
    profile = json.loads((run / "profile.json").read_text())
    for stage in ("frame_encode", "net_send", "frame_decode", "clip", "prefill", "net_receive", "reply_decode"):
        assert stage in profile["stages"], f"profile lacks {stage}: {sorted(profile['stages'])}"
    network = profile["network"]
    assert network["steps"] == 4 and network["bytes_up"]["p50"] > 10_000 and network["bytes_down"]["p50"] > 100
    assert network["send_ms"]["p50"] >= 0 and network["server_ms"]["p50"] > 0
    trace = json.loads((run / "trace.json").read_text())
    assert {"net_send", "net_receive"} <= {e["name"] for e in trace["traceEvents"]}
    header = read_header(tmp_path / "mem" / "r1.d3m")
    assert header["summary"]["frames"] == 4, "the server keeps the robot's memory on disk"
    # both processes opened loopback-only sessions with scouting off
    for log in (server.log, out.stderr):
        assert "multicast scouting off, gossip off" in log and "loopback only: yes" in log, log[-2000:]


def test_two_robots_on_one_server_keep_separate_memories(tiny_build, tmp_path) -> None:
    port = free_port()
    r1, r2 = robot_file(tmp_path, "r1"), robot_file(tmp_path, "r2")
    with ServeProcess(tiny_build, port, tmp_path / "mem", "r1,r2") as server:
        procs = [subprocess.Popen(robot_cmd(server.endpoint, robot, tmp_path / f"runs-{robot.stem}", steps=steps,
                                            source=source), cwd=REPO, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True)
                 for robot, steps, source in ((r1, 3, str(REPO / "tests/data/static")),
                                              (r2, 1, str(REPO / "tests/data/dynamic")))]
        outs = [p.communicate(timeout=600) for p in procs]
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err[-3000:]
    frames = {r: read_header(tmp_path / "mem" / f"{r}.d3m")["summary"]["frames"] for r in ("r1", "r2")}
    assert frames == {"r1": 4, "r2": 2}
    assert the_run(tmp_path / "runs-r1")[1]["memory"]["frames"] == 4
    assert the_run(tmp_path / "runs-r2")[1]["memory"]["frames"] == 2


def test_the_server_bounds_each_robots_memory_by_its_robot_file(tiny_build, tmp_path) -> None:
    """The robot file's [memory] section travels with the frames: the server's map of r1 stays within r1's
    max_points, while r2 (no section) keeps the reference's unbounded memory on the same fixture."""
    port = free_port()
    r1 = robot_file(tmp_path, "r1", memory={"max_points": 700, "max_points_per_voxel": 8, "density_voxel_m": 0.25})
    r2 = robot_file(tmp_path, "r2")
    with ServeProcess(tiny_build, port, tmp_path / "mem", "r1,r2") as server:
        for robot in (r1, r2):
            out = run_robot(server.endpoint, robot, tmp_path / f"runs-{robot.stem}", steps=3)
            assert out.returncode == 0, out.stderr[-3000:]
    points = {r: read_header(tmp_path / "mem" / f"{r}.d3m")["summary"]["points"] for r in ("r1", "r2")}
    assert points["r1"] <= 700 < points["r2"], points
    assert "robot r1: memory bounds MemoryLimits(max_points=700" in server.log, server.log[-2000:]


def test_bad_memory_limits_from_a_robot_are_a_config_error() -> None:
    import pytest

    from runtime.errors import ConfigError
    from runtime.remote.robots import parse_memory_limits

    assert parse_memory_limits(None).max_points is None
    assert parse_memory_limits({"max_points_per_voxel": 8}).max_points_per_voxel == 8
    for raw, match in (([1, 2], "must be a table"), ({"max_pts": 5}, r"unknown \[memory\] key\(s\) \['max_pts'\]"),
                       ({"max_points": "many"}, "whole number"), ({"density_voxel_m": 0.3}, "must divide"),
                       ({"density_voxel_m": 1e-300}, "at least 0.01 m"), ({"max_points_per_voxel": True}, "whole")):
        with pytest.raises(ConfigError, match=match):
            parse_memory_limits(raw)


def test_run_without_build_or_remote_is_refused(tmp_path) -> None:
    out = subprocess.run([*robot_cmd("tcp/127.0.0.1:1", robot_file(tmp_path, "r1"), tmp_path / "runs")[:4],
                          "--source", "sim"], cwd=REPO, capture_output=True, text=True, timeout=120)
    # robot_cmd()[:4] is `python -m runtime.cli profile`: no --build, no --remote
    assert out.returncode == 1 and "--build BUILD (or --remote" in out.stderr
    assert not (tmp_path / "runs").exists()
