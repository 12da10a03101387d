"""Shared test fixtures: paths to the repo, shared/ and the recorded fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
DATA = REPO / "tests" / "data"
REAL_D435_BAG = SHARED / "data" / "realsense" / "single_depth_color_640x480.bag"


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def real_d435_bag() -> Path:
    assert REAL_D435_BAG.exists(), f"the shared D435 recording is missing at {REAL_D435_BAG}"
    return REAL_D435_BAG


BUILD_CACHE = REPO / "build" / "test-cache"


def _cached_build(preset: str, quant: str) -> Path:
    """Export a build once per machine into build/test-cache and reuse it while it still verifies."""
    from export.pipeline import export_build  # tests may import export; the runtime may not
    from runtime.build.manifest import BuildError, load_build

    out = BUILD_CACHE / f"{preset}-{quant}"
    if out.exists():
        try:
            load_build(out)
            return out
        except BuildError:
            pass
    export_build(preset=preset, quant=quant, out=out, force=True)
    return out


@pytest.fixture(scope="session")
def tiny_build() -> Path:
    """The `tiny` build (random weights, small widths), exported from scratch on first use."""
    return _cached_build("tiny", "fp32")


@pytest.fixture(scope="session")
def demo_build() -> Path:
    """The `demo` build (real SmolLM2-135M LLM, small random encoders) at fp32."""
    return _cached_build("demo", "fp32")
