"""The one-pass forms of per-cell and per-set loops give the same floats as the loops they replace."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.memory.grid import GridTransform, block_medians
from runtime.memory.instances import centre_of, centres_of
from runtime.memory.store import PatchStore
from runtime.sources.tum import TumFolder
from tests.memory_state_hash import DATA


def loop_medians(depth_m: np.ndarray, cells: np.ndarray, n: int, col_edges, row_edges) -> np.ndarray:
    """The per-cell loop `grid_depth` ran before: np.median of each block's valid pixels, 0 where none."""
    out = np.zeros(cells.size, np.float32)
    for i, k in enumerate(cells.tolist()):
        r, c = divmod(k, n)
        block = depth_m[row_edges[r] : row_edges[r + 1], col_edges[c] : col_edges[c + 1]]
        good = block[block > 0]
        out[i] = float(np.median(good)) if good.size else 0.0
    return out


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_block_medians_equal_np_median_bit_for_bit(dtype):
    rng = np.random.default_rng(3)
    grid = GridTransform(480, 640, 24)
    cols, rows = grid.cell_bounds_px()
    for trial in range(20):
        depth = rng.uniform(0.3, 5.0, (480, 640)).astype(dtype)
        depth[rng.random((480, 640)) < rng.uniform(0.0, 1.0)] = 0.0
        depth[:, : 30 * (trial % 3)] = 0.0  # whole blocks without depth: 0
        cells = rng.choice(576, 60, replace=False)
        got = block_medians(depth, cells, 24, cols, rows)
        want = loop_medians(depth, cells, 24, cols, rows)
        assert got.dtype == np.float32
        np.testing.assert_array_equal(got.view(np.uint32), want.view(np.uint32))


def test_block_medians_on_recorded_depth():
    frame = next(iter(TumFolder(DATA / "static")))
    grid = GridTransform(frame.height, frame.width, 24)
    cols, rows = grid.cell_bounds_px()
    cells = np.arange(576)
    got = block_medians(frame.depth_m, cells, 24, cols, rows)
    np.testing.assert_array_equal(got, loop_medians(frame.depth_m, cells, 24, cols, rows))
    assert (got > 0).any()


def test_centres_of_equal_centre_of_bit_for_bit():
    rng = np.random.default_rng(4)
    store = PatchStore(4, 4096)
    n = 4000
    positions = rng.uniform(-80, 80, (n, 3)).astype(np.float32)
    store.insert(positions, np.zeros(n), np.zeros(n), np.zeros((n, 4), np.float16), seq=0)
    slots = np.flatnonzero(store.alive)
    for _ in range(20):
        sets = [rng.choice(slots, int(rng.integers(1, 900)), replace=False) for _ in range(int(rng.integers(1, 40)))]
        want = np.stack([centre_of(store, s) for s in sets])
        np.testing.assert_array_equal(centres_of(store, sets).view(np.uint32), want.view(np.uint32))
    assert centres_of(store, []).shape == (0, 3)
