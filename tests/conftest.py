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
