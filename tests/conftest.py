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
