"""Faults of the split, each with a real server process on 127.0.0.1: lost, restarted, stale, mismatched, foreign."""

from __future__ import annotations

import json
import subprocess

from runtime.sources.mcap_recording import McapRecording
from tests.conftest import REPO
from tests.remote_procs import ServeProcess, free_port, robot_cmd, robot_file, run_robot, the_run


def test_server_dies_mid_step_base_at_rest_then_halted_server_lost(tiny_build, tmp_path) -> None:
    port = free_port()
    robot = robot_file(tmp_path, "r1", server_lost_s=2.0)
    server = ServeProcess(tiny_build, port, tmp_path / "mem", "r1", "--fault-exit-at-frame", "3").wait_ready()
    out = run_robot(server.endpoint, robot, tmp_path / "runs", steps=6, source="sim")
    assert server.stop() == 3, server.log[-2000:]
    assert out.returncode == 1, out.stderr[-3000:]
    run, summary = the_run(tmp_path / "runs")
    assert summary["ended_by"] == "halted:server_lost" and summary["steps"] == 2
    assert "base at rest, waiting up to 2.0 s" in out.stderr and "server_lost_s = 2.0 s" in out.stderr
    assert (run / "profile.json").exists() and (run / "trace.json").exists()
    statuses = [rec for _, _, rec in McapRecording(run / "recording.mcap").iter_json("/dynam3d/base_status")]
    assert len(statuses) == 2 and not statuses[-1]["moving"], "the base must be at rest while the server is away"
    assert "stopping the base at the end failed" not in out.stderr


def test_server_restart_robot_reconnects_and_server_reloads_memory(tiny_build, tmp_path) -> None:
    port = free_port()
    robot = robot_file(tmp_path, "r1", server_lost_s=300.0)
    first = ServeProcess(tiny_build, port, tmp_path / "mem", "r1", "--fault-exit-at-frame", "3").wait_ready()
    proc = subprocess.Popen(robot_cmd(first.endpoint, robot, tmp_path / "runs", steps=4), cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert first.proc.wait(600) == 3, first.log[-2000:]
        with ServeProcess(tiny_build, port, tmp_path / "mem", "r1") as second:
            _, err = proc.communicate(timeout=600)
    finally:
        proc.kill()
    assert proc.returncode == 0, err[-3000:]
    run, summary = the_run(tmp_path / "runs")
    assert summary["ended_by"] == "step_limit" and summary["steps"] == 5
    assert summary["memory"]["frames"] == 5, "the restarted server went on with the saved memory"
    assert "memory of robot r1 loaded from" in second.log and "'frames': 2" in second.log, second.log[-2000:]
    assert "episode" in second.log and "resumed at step 2" in second.log
    assert "is back after" in err
    network = json.loads((run / "profile.json").read_text())["network"]
    assert len(network["reconnects_s"]) == 1


def test_late_decisions_are_discarded(tiny_build, tmp_path) -> None:
    port = free_port()
    robot = robot_file(tmp_path, "r1", decision_max_age_s=0.2)
    with ServeProcess(tiny_build, port, tmp_path / "mem", "r1", "--fault-delay-s", "0.5") as server:
        out = run_robot(server.endpoint, robot, tmp_path / "runs", steps=1)
    assert out.returncode == 0, out.stderr[-3000:]
    _, summary = the_run(tmp_path / "runs")
    assert summary["actions"] == ["hold", "hold"]
    assert "discarded a decision" in out.stderr and "decision_max_age_s = 0.2 s" in out.stderr


def test_decisions_for_another_frame_are_discarded(tiny_build, tmp_path) -> None:
    port = free_port()
    robot = robot_file(tmp_path, "r1")
    with ServeProcess(tiny_build, port, tmp_path / "mem", "r1", "--fault-stamp-offset-s", "-0.5") as server:
        out = run_robot(server.endpoint, robot, tmp_path / "runs", steps=1)
    assert out.returncode == 0, out.stderr[-3000:]
    run, summary = the_run(tmp_path / "runs")
    assert summary["actions"] == ["hold", "hold"]
    assert "discarded a decision made for another frame" in out.stderr
    steps = [rec for _, _, rec in McapRecording(run / "recording.mcap").iter_json("/dynam3d/step")]
    assert all("made from another frame" in s["note"] and not s["motions"] for s in steps)


def test_schema_mismatch_is_a_clear_error_on_both_sides(tiny_build, tmp_path) -> None:
    port = free_port()
    robot = robot_file(tmp_path, "r1", server_lost_s=60.0)
    with ServeProcess(tiny_build, port, tmp_path / "mem", "r1", "--fault-schema-version", "99") as server:
        out = run_robot(server.endpoint, robot, tmp_path / "runs")
    assert out.returncode == 1 and "Traceback" not in out.stderr
    assert "the server speaks remote schema 99, this robot 1" in out.stderr
    assert "the robot r1 speaks remote schema 1, this server 99" in server.log
    assert not (tmp_path / "runs").exists(), "nothing may start before the handshake"


def test_unknown_robot_is_refused_and_logged(tiny_build, tmp_path) -> None:
    port = free_port()
    robot = robot_file(tmp_path, "stranger", server_lost_s=60.0)
    with ServeProcess(tiny_build, port, tmp_path / "mem", "r1") as server:
        out = run_robot(server.endpoint, robot, tmp_path / "runs")
    assert out.returncode == 1 and "Traceback" not in out.stderr
    assert "server workstation refused robot stranger" in out.stderr and "--robots stranger" in out.stderr
    assert "refused a message on dynam3d/robot/stranger/hello" in server.log
    assert not (tmp_path / "mem" / "stranger.d3m").exists() and not (tmp_path / "runs").exists()


def test_decisions_from_another_server_are_refused(tiny_build, tmp_path) -> None:
    port = free_port()
    robot = robot_file(tmp_path, "r1", server_lost_s=2.0)
    with ServeProcess(tiny_build, port, tmp_path / "mem", "r1", "--server-id", "intruder") as server:
        out = run_robot(server.endpoint, robot, tmp_path / "runs")
    assert out.returncode == 1 and "Traceback" not in out.stderr
    assert "refused a welcome from server 'intruder'" in out.stderr
    assert "no dynam3d server 'workstation' answered robot r1" in out.stderr
    assert not (tmp_path / "runs").exists()


def test_a_failing_step_is_refused_and_the_server_serves_on(tiny_build, tmp_path) -> None:
    port = free_port()
    robot = robot_file(tmp_path, "r1")
    with ServeProcess(tiny_build, port, tmp_path / "mem", "r1", "--fault-fail-at-frame", "2") as server:
        first = run_robot(server.endpoint, robot, tmp_path / "runs-1", steps=3)
        second = run_robot(server.endpoint, robot, tmp_path / "runs-2", steps=1)
        assert server.proc.poll() is None, "one failed step must not stop the server"
    assert first.returncode == 1 and "Traceback" not in first.stderr
    assert "refused robot r1: server error: fault injection: step failed at frame 2" in first.stderr
    run, summary = the_run(tmp_path / "runs-1")
    assert summary["ended_by"] == "halted:server_refused" and summary["steps"] == 1
    assert (run / "profile.json").exists()
    assert "answering dynam3d/robot/r1/step failed" in server.log and "RuntimeError" in server.log
    assert second.returncode == 0, second.stderr[-3000:]
    assert the_run(tmp_path / "runs-2")[1]["ended_by"] == "step_limit"
