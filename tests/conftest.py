"""Test fixtures every test file may use: paths to the repo and its recorded fixtures, and the cached builds."""

from __future__ import annotations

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


def _cached_build(preset: str) -> Path:
    from tools.build_cache import cached_build

    try:
        return cached_build(preset, "fp32")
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


# Whole files in the slow tier: closed-loop sim episodes, two-process (Zenoh, firmware) runs and real-time bridge
# timing, and whole-build exports at other precisions. They are the heart of the safety checks and CI runs them all;
# the fast tier is for the edit-test loop.
SLOW_FILES = frozenset({
    "test_bench_gpu.py", "test_bridge_cli.py", "test_bridge_faults.py", "test_bridge_freeze.py",
    "test_bridge_heading.py", "test_bridge_link.py", "test_bridge_motion.py", "test_export_fp16.py",
    "test_loop_cli.py", "test_loop_sim.py", "test_models_memory.py", "test_remote_faults.py", "test_remote_loop.py",
    "test_safety_sim.py", "test_viz_browser.py", "test_workflows.py",
})


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Tests that need the demo build (its export alone takes minutes) or live in `SLOW_FILES` are `slow`:
    `pytest -m "not slow"` leaves them out."""
    for item in items:
        if "demo_build" in getattr(item, "fixturenames", ()) or item.path.name in SLOW_FILES:
            item.add_marker(pytest.mark.slow)
