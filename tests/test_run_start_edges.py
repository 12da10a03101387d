"""`dynam3d run|profile` at its edges as a new user meets them: refusals before anything loads or any folder is
made, saves that each land on their own, and a double Ctrl-C that does not cut the saves short."""

from __future__ import annotations

import json
import resource
import signal
import subprocess
import sys
import time

import pytest

from tests.conftest import REPO

STATIC = str(REPO / "tests" / "data" / "static")
BAG = str(REPO / "tests" / "data" / "realsense" / "single_depth_color_640x480.bag")


def _cli(*args: str, timeout: float = 120, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "runtime.cli", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout, **kw)


def _error_line(stderr: str) -> str:
    lines = [x for x in stderr.splitlines() if ": error:" in x]
    assert lines, stderr[-2000:]
    return lines[-1]


def test_empty_instruction_is_a_usage_error(tmp_path) -> None:
    for text in ("", "   "):
        out = _cli("run", "--build", "build/none", "--source", STATIC, "--instruction", text,
                   "--runs-dir", str(tmp_path / "runs"))
        assert out.returncode == 2 and "--instruction" in out.stderr and "must not be empty" in out.stderr
    assert not (tmp_path / "runs").exists()


def test_a_bag_without_poses_is_refused_before_anything_loads(tmp_path) -> None:
    runs = tmp_path / "runs"
    # no build at all: the refusal comes first, so nothing was loaded
    out = _cli("run", "--build", str(tmp_path / "no_build"), "--source", BAG, "--dry-run", "--runs-dir", str(runs))
    line = _error_line(out.stderr)
    assert out.returncode == 1 and "--poses FILE" in line and "single_depth_color_640x480.bag" in line, out.stderr
    assert not runs.exists()


def test_a_missing_source_leaves_no_run_folder(tiny_build, tmp_path) -> None:
    runs = tmp_path / "runs"
    out = _cli("run", "--build", str(tiny_build), "--source", str(tmp_path / "nothing.mcap"), "--dry-run",
               "--runs-dir", str(runs))
    assert out.returncode == 1 and "nothing.mcap" in _error_line(out.stderr)
    assert not runs.exists() or list(runs.iterdir()) == []


HIDE_ORT = """
import importlib.abc, sys
class Hide(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "onnxruntime" or name.startswith("onnxruntime."):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None
sys.meta_path.insert(0, Hide())
from runtime.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_without_onnxruntime_run_names_the_extra_to_install(tiny_build, tmp_path) -> None:
    """A bare `pip install .` has no onnxruntime: the import system here is made to not find it."""
    runs = tmp_path / "runs"
    out = subprocess.run([sys.executable, "-c", HIDE_ORT, "run", "--build", str(tiny_build), "--source", STATIC,
                          "--dry-run", "--runs-dir", str(runs)], cwd=REPO, capture_output=True, text=True, timeout=120)
    line = _error_line(out.stderr)
    assert out.returncode == 1, out.stderr[-2000:]
    assert "onnxruntime" in line and "'.[cpu]'" in line and "'.[gpu]'" in line
    assert "Traceback" not in out.stderr and not runs.exists()


def _limit_file_size(limit: int):
    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return apply


def test_profile_move_under_a_file_size_limit_saves_every_artifact_that_fits(tiny_build, tmp_path) -> None:
    pytest.importorskip("pybullet", reason="profile --move on the sim needs the [sim] extra")
    runs = tmp_path / "runs"
    out = _cli("profile", "--build", str(tiny_build), "--source", "sim", "--steps", "2", "--move",
               "--runs-dir", str(runs), timeout=240, preexec_fn=_limit_file_size(250_000))
    line = _error_line(out.stderr)
    assert out.returncode == 1, out.stderr[-3000:]
    assert "memory.d3m" in line and "ulimit -f" in line and "was saved" in line
    (run,) = list(runs.iterdir())
    names = sorted(p.name for p in run.iterdir())
    assert names == ["profile.json", "recording.mcap", "stages.png", "summary.json", "trace.json"], names
    assert json.loads((run / "summary.json").read_text())["steps"] == 3  # the warm-up step and the two profiled
    assert (run / "stages.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_two_sigints_50_ms_apart_do_not_cut_the_saves_short(tiny_build, tmp_path) -> None:
    pytest.importorskip("pybullet", reason="the run uses --source sim")
    runs = tmp_path / "runs"
    proc = subprocess.Popen(
        # profile --move: the same loop and saves as run, but a "stop." of the random-weight policy does not end the
        # episode before the signals arrive
        [sys.executable, "-m", "runtime.cli", "profile", "--build", str(tiny_build), "--source", "sim", "--move",
         "--steps", "50", "--runs-dir", str(runs)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        deadline = time.monotonic() + 120
        for line in proc.stdout:
            if line.startswith("episode:"):
                break
            assert time.monotonic() < deadline
        time.sleep(0.5)  # into the first steps
        proc.send_signal(signal.SIGINT)
        time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 0, stderr[-2000:]
    # two signals that close may reach Python as one (it coalesces a pending signal): either way nothing is cut short;
    # the ignored-second-signal path itself is tested in-process in tests/test_loop_shutdown.py
    assert "aborting the shutdown" not in stderr and "KeyboardInterrupt" not in stderr
    (run,) = list(runs.iterdir())
    names = sorted(p.name for p in run.iterdir())
    assert names == ["memory.d3m", "profile.json", "recording.mcap", "stages.png", "summary.json", "trace.json"]
    assert json.loads((run / "summary.json").read_text())["ended_by"] == "signal:SIGINT"


def test_a_missing_optional_dependency_anywhere_names_its_extra() -> None:
    """The CLI's error funnel: a ModuleNotFoundError of an optional dependency is an install step, not a bug."""
    from runtime.user_errors import user_message

    msg = user_message(ModuleNotFoundError("No module named 'onnxruntime.capi'", name="onnxruntime.capi"))
    assert msg is not None and "pip install '.[cpu]'" in msg and "'.[gpu]'" in msg
    assert "'.[remote]'" in user_message(ModuleNotFoundError("x", name="zenoh"))
    assert user_message(ModuleNotFoundError("No module named 'runtime.nope'", name="runtime.nope")) is None  # a bug
