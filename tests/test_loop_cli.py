"""`dynam3d run` as a user starts it: refusals before anything moves, and a clean stop on SIGINT."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("pybullet", reason="needs the [sim] extra (the runs use --source sim)")

from tests.conftest import REPO


def _cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "runtime.cli", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)


def test_tampered_build_is_refused_before_the_loop_starts(tiny_build, tmp_path) -> None:
    copy = tmp_path / "tiny"
    shutil.copytree(tiny_build, copy)
    victim = next(p for p in sorted(copy.glob("*.onnx")))
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0xFF
    victim.write_bytes(bytes(data))
    runs = tmp_path / "runs"
    out = _cli("run", "--build", str(copy), "--source", "sim", "--runs-dir", str(runs), "--no-record")
    assert out.returncode == 1, out.stderr
    assert victim.name in out.stderr and "Traceback" not in out.stderr
    assert not runs.exists(), "a run folder was created for a refused build"


def test_build_of_another_profile_is_refused(tiny_build, tmp_path) -> None:
    out = _cli("run", "--build", str(tiny_build), "--source", "sim", "--compat", "reference", "--runs-dir",
               str(tmp_path), "--no-record")
    assert out.returncode == 1
    assert "exported for the 'paper' profile" in out.stderr  # tiny: random weights -> paper (issue 18)


def test_missing_build_says_how_to_make_one(tmp_path) -> None:
    out = _cli("run", "--build", str(tmp_path / "nope"), "--source", "sim")
    assert out.returncode == 1 and "dynam3d export" in out.stderr


def test_live_run_without_robot_file_is_refused(tiny_build) -> None:
    out = _cli("run", "--build", str(tiny_build))
    assert out.returncode == 1 and "--robot" in out.stderr


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_the_base_and_saves_the_run(tiny_build, tmp_path, signum) -> None:
    runs = tmp_path / "runs"
    proc = subprocess.Popen(
        [sys.executable, "-m", "runtime.cli", "run", "--build", str(tiny_build), "--source", "sim", "--max-steps",
         "50", "--runs-dir", str(runs), "--no-record"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        deadline = time.monotonic() + 120
        for line in proc.stdout:
            if line.startswith("episode:"):
                break
            assert time.monotonic() < deadline
        proc.send_signal(signum)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 0, stderr[-2000:]
    (run,) = list(Path(runs).iterdir())
    summary = json.loads((run / "summary.json").read_text())
    assert summary["ended_by"] == f"signal:{signal.Signals(signum).name}"
    assert (run / "memory.d3m").stat().st_size > 0
    assert (run / "profile.json").exists() and (run / "trace.json").exists()
    assert "stopping the base" in stderr


def test_replay_run_writes_a_replayable_recording_and_a_rerun_file(tiny_build, tmp_path) -> None:
    pytest.importorskip("rerun", reason="--viz needs the [viz] extra")
    runs = tmp_path / "runs"
    out = _cli("run", "--build", str(tiny_build), "--source", str(REPO / "tests" / "data" / "static"),
               "--max-steps", "2", "--runs-dir", str(runs), "--viz")
    assert out.returncode == 0, out.stderr[-2000:]
    (run,) = list(runs.iterdir())
    rrd = (run / "viz.rrd").read_bytes()
    assert rrd[:4] == b"RRF2"
    for entity in (b"camera/image/rgb", b"camera/depth/image", b"world/memory/points", b"world/path", b"decision/now"):
        assert entity in rrd, entity
    replay = _cli("replay", str(run / "recording.mcap"))
    assert replay.returncode == 0, replay.stderr
    steps = json.loads((run / "summary.json").read_text())["steps"]
    assert f"{steps} frames from" in replay.stdout


def test_keep_memory_carries_the_map_from_episode_to_episode(tiny_build, tmp_path) -> None:
    """Lifelong memory: the second episode starts from what the first one saved, and saves it back."""
    static = str(REPO / "tests" / "data" / "static")
    memory = tmp_path / "scene.d3m"
    runs = tmp_path / "runs"
    first = _cli("run", "--build", str(tiny_build), "--source", static, "--max-steps", "2", "--runs-dir", str(runs),
                 "--no-record", "--memory", str(memory), "--keep-memory")
    assert first.returncode == 0, first.stderr[-2000:]
    frames_after_first = json.loads(_cli("memory", "inspect", str(memory), "--json").stdout)["frames"]
    second = _cli("run", "--build", str(tiny_build), "--source", static, "--max-steps", "2", "--runs-dir", str(runs),
                  "--no-record", "--memory", str(memory), "--keep-memory")
    assert second.returncode == 0, second.stderr[-2000:]
    frames_after_second = json.loads(_cli("memory", "inspect", str(memory), "--json").stdout)["frames"]
    assert frames_after_first >= 1 and frames_after_second > frames_after_first
    assert "memory loaded from" in second.stderr


def test_memory_from_another_build_is_refused(tiny_build, tmp_path) -> None:
    garbage = tmp_path / "scene.d3m"
    garbage.write_bytes(b"not a memory file")
    out = _cli("run", "--build", str(tiny_build), "--source", str(REPO / "tests" / "data" / "static"),
               "--runs-dir", str(tmp_path / "runs"), "--no-record", "--memory", str(garbage))
    assert out.returncode == 1 and "scene.d3m" in out.stderr and "Traceback" not in out.stderr
    assert garbage.read_bytes() == b"not a memory file"
