"""Shared test fixtures: paths to the repo, shared/ and the recorded fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
DATA = REPO / "tests" / "data"
_BAG_NAME = "single_depth_color_640x480.bag"
# tests/data/realsense/ when the fixture is in the repository, else the shared copy next to the checkout
REAL_D435_BAG = next((p for p in (DATA / "realsense" / _BAG_NAME, SHARED / "data" / "realsense" / _BAG_NAME,
                                  Path("/work/shared/data/realsense") / _BAG_NAME) if p.exists()),
                     DATA / "realsense" / _BAG_NAME)


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def real_d435_bag() -> Path:
    assert REAL_D435_BAG.exists(), f"the shared D435 recording is missing at {REAL_D435_BAG}"
    return REAL_D435_BAG


@pytest.fixture(scope="session")
def tiny_build() -> Path:
    """The `tiny` build (random weights, small widths), exported from scratch on first use."""
    from tools.build_cache import cached_build

    return cached_build("tiny", "fp32")


@pytest.fixture(scope="session")
def demo_build() -> Path:
    """The `demo` build (real SmolLM2-135M LLM, small random encoders) at fp32."""
    from tools.build_cache import cached_build

    return cached_build("demo", "fp32")
