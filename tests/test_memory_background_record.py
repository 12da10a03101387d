"""The vectorised structure test decides as the per-segment implementation did: tests/data/background/decisions.npz
holds that implementation's inputs and outputs on the fixtures (made before the change; see tests/data/README.md)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from runtime.memory.background import background_segments, structure_flags
from runtime.memory.ransac_pairs import hypothesis_pairs

RECORD = Path(__file__).resolve().parent / "data" / "background" / "decisions.npz"


def recorded_calls():
    d = np.load(RECORD)
    si = pi = 0
    for g, dz, cam_z, floor_z in d["calls"]:
        g = int(g)
        lengths = d["lengths"][si : si + g]
        n = int(lengths.sum())
        yield (d["points"][pi : pi + n], lengths, dz, cam_z, floor_z, d["decisions"][si : si + g],
               d["masks"][pi : pi + n])
        si, pi = si + g, pi + n
    assert si == d["lengths"].size and pi == d["points"].shape[0]


def test_same_segment_decisions_and_point_flags_as_the_recorded_implementation():
    segments = background = 0
    for pts, lengths, dz, cam_z, floor_z, want, want_flags in recorded_calls():
        sets = np.split(pts, np.cumsum(lengths)[:-1]) if lengths.size else []
        got = background_segments(sets, dz, cam_z, floor_z)
        np.testing.assert_array_equal(got, want)
        pw = pts.astype(np.float64)
        pw[:, 2] += dz
        np.testing.assert_array_equal(structure_flags(pw, lengths, cam_z, floor_z), want_flags)
        segments += lengths.size
        background += int(want.sum())
    assert segments > 900 and 0.2 < background / segments < 0.6  # the record holds both kinds, many of each


def test_hypothesis_pairs_are_the_draws_of_generator_choice():
    sizes = np.arange(6, 700)
    first, after = hypothesis_pairs(sizes, np.zeros(sizes.size, np.int64), 48)
    second_sizes = np.maximum(6, sizes // 3)
    second, _ = hypothesis_pairs(second_sizes, after, 48)
    for k in range(0, sizes.size, 7):
        rng = np.random.default_rng(0)
        a = np.array([rng.choice(int(sizes[k]), 2, replace=False) for _ in range(48)])
        b = np.array([rng.choice(int(second_sizes[k]), 2, replace=False) for _ in range(48)])
        np.testing.assert_array_equal(first[k], a)
        np.testing.assert_array_equal(second[k], b)


def test_exact_path_after_a_rejected_draw_matches_generator_choice():
    # n = 2^31 + 1 rejects about half the draws: the one-at-a-time path must follow numpy's stream through them
    n = 2**31 + 1
    pairs, _ = hypothesis_pairs(np.array([n]), np.array([0]), 8)
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(pairs[0], np.array([rng.choice(n, 2, replace=False) for _ in range(8)]))
