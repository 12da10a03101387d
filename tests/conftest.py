"""Test fixtures every test file may use: paths to the repo and its recorded fixtures, and the cached builds."""

from __future__ import annotations

import importlib.util
import os
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data"
REAL_D435_BAG = DATA / "realsense" / "single_depth_color_640x480.bag"  # Apache-2.0, see LICENSE.md there


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def real_d435_bag() -> Path:
    assert REAL_D435_BAG.exists(), f"the D435 recording is missing at {REAL_D435_BAG} (committed with the repo)"
    return REAL_D435_BAG


# the modules an export needs; a robot install has none of them and skips the tests that need a build it cannot make
EXPORT_MODULES = ("torch", "transformers", "onnx", "onnxscript")


def _cached_build(preset: str, quant: str = "fp32") -> Path:
    from tools.build_cache import cached_build

    try:
        return cached_build(preset, quant)
    except ModuleNotFoundError as exc:
        if exc.name in EXPORT_MODULES:
            pytest.skip(f"no verified {preset} build in build/test-cache and no [export] extra to export one")
        raise


@pytest.fixture(scope="session")
def tiny_build() -> Path:
    """The `tiny` build (random weights, small widths), exported from scratch on first use."""
    return _cached_build("tiny")


@pytest.fixture(scope="session")
def demo_build() -> Path:
    """The `demo` build (real SmolLM2-135M LLM, small random encoders) at fp32; its tests are in the slow tier."""
    return _cached_build("demo")


@pytest.fixture(scope="session")
def tiny_fp16_build() -> Path:
    """The `tiny` build at fp16 (the CPU provider's fp16 recipes), exported from scratch on first use."""
    return _cached_build("tiny", "fp16")


# The builds a fresh clone (or a change to the export code) has to export are made ahead in one background process at
# nice 19: the suite keeps about one of the two cores busy, so the exports take the idle one while the tests run. The
# fixtures still go through `cached_build`, which waits on the entry's lock for that export and then verifies the build
# as ever. An entry whose stamp matches the export code is left to its fixture (nothing runs in the background).
# The files with a test that uses a build in `RUN_LAST` (only a few files; the demo build's export alone takes
# minutes) run after all the others, so its export has the time of the rest of the suite; `tiny_build` is used
# from the first files on and is simply made ahead of them.
NICE = ["nice", "-n", "19"] if shutil.which("nice") else []


def _idle_priority() -> None:
    """In the prefetch process, before the export starts: Linux's idle scheduling class, so the export only runs when
    no test thread wants the core (nice 19 still takes slices from a busy test; a late control tick of a real-time
    bridge test turned a 45 degree turn 1.4 degrees too far once). Elsewhere nice 19 alone."""
    if hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_IDLE"):
        try:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        except OSError:
            pass


PREFETCH = {"tiny_build": ("tiny", "fp32"), "tiny_fp16_build": ("tiny", "fp16"), "demo_build": ("demo", "fp32")}
RUN_LAST = frozenset({"tiny_fp16_build", "demo_build"})


class _Prefetch:
    """The background `tools.build_cache` process of `PREFETCH`'s builds the collected tests use (one at a time)."""

    def __init__(self, builds: list[tuple[str, str]]) -> None:
        self.builds, self.proc, self.stopped = builds, None, False
        self.lock = threading.Lock()
        self.thread = threading.Thread(target=self._run, name="build-prefetch", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        log = REPO / "build" / "test-cache-prefetch.log"
        log.parent.mkdir(parents=True, exist_ok=True)
        with open(log, "w") as out:
            for preset, quant in self.builds:
                with self.lock:
                    if self.stopped:
                        return
                    self.proc = subprocess.Popen([*NICE, sys.executable, "-m", "tools.build_cache", preset, quant],
                                                 cwd=REPO, stdout=out, stderr=subprocess.STDOUT,
                                                 stdin=subprocess.DEVNULL, preexec_fn=_idle_priority)
                self.proc.wait()  # a failed export is the fixture's to report: it exports again in the foreground

    def stop(self) -> None:
        """At the session's end: a process whose builds are all made is let exit; an export still running (its tests
        deselected or interrupted) gets SIGINT, which removes its partial folder, as Ctrl-C on `dynam3d export` does."""
        from tools.build_cache import stamp_matches

        with self.lock:
            self.stopped = True
            proc = self.proc
        if proc is not None and proc.poll() is None:
            if not all(stamp_matches(*build) for build in self.builds):
                proc.send_signal(signal.SIGINT)
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        self.thread.join(5)


_prefetch: _Prefetch | None = None


def pytest_collection_finish(session: pytest.Session) -> None:
    """Start `_Prefetch` for the builds the collected tests use and the cache lacks (or has from other export code),
    where this install can export (not a robot install)."""
    global _prefetch
    if session.config.option.collectonly or any(importlib.util.find_spec(m) is None for m in EXPORT_MODULES):
        return
    from tools.build_cache import stamp_matches

    used = set().union(*(getattr(item, "fixturenames", ()) for item in session.items)) if session.items else set()
    builds = [build for name, build in PREFETCH.items() if name in used and not stamp_matches(*build)]
    if builds:
        _prefetch = _Prefetch(builds)


def pytest_sessionfinish(session: pytest.Session) -> None:
    global _prefetch
    if _prefetch is not None:
        _prefetch.stop()
        _prefetch = None


# Whole files in the slow tier: closed-loop sim episodes, two-process (Zenoh, firmware) runs and real-time bridge
# timing, and whole-build exports at other precisions. They are the heart of the safety checks and CI runs them all;
# the fast tier is for the edit-test loop.
SLOW_FILES = frozenset({
    "test_bench_gpu.py", "test_bridge_cli.py", "test_bridge_faults.py", "test_bridge_freeze.py",
    "test_bridge_heading.py", "test_bridge_link.py", "test_bridge_motion.py", "test_export_fp16.py",
    "test_loop_cli.py", "test_loop_sim.py", "test_models_memory.py", "test_remote_faults.py", "test_remote_loop.py",
    "test_safety_sim.py", "test_viz_browser.py", "test_workflows.py",
})


# The bridge's real-time files: control loops with tick deadlines and link timeouts against a sim base on threads.
REALTIME_FILES = frozenset({
    "test_bridge_faults.py", "test_bridge_freeze.py", "test_bridge_guard.py", "test_bridge_heading.py",
    "test_bridge_link.py", "test_bridge_motion.py", "test_bridge_speed_cap.py",
})


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Tests that need the demo build (its export alone takes minutes) or live in `SLOW_FILES` are `slow`:
    `pytest -m "not slow"` leaves them out. The files with a test that uses a `RUN_LAST` build run last, each file
    whole and in its own order (their module fixtures are made once), so its background export has the time of the
    rest of the suite; the real-time bridge files (`REALTIME_FILES`) run after them, when every background export
    has ended (those files' fixtures waited for it), so no export shares the cores with their control loops."""
    late = set()
    for item in items:
        names = getattr(item, "fixturenames", ())
        if "demo_build" in names or item.path.name in SLOW_FILES:
            item.add_marker(pytest.mark.slow)
        if any(name in RUN_LAST for name in names):
            late.add(item.path)

    def place(item: pytest.Item) -> int:
        return 2 if item.path.name in REALTIME_FILES else 1 if item.path in late else 0

    items.sort(key=place)  # stable: every other order is kept
