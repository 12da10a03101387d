"""The merge proposals' brute force over the synced copy of the live centres: exact against a full float64 ranking
where its matrix-product prefilter cannot tell rows apart (ties, near-ties far from the origin), and in step with
the table through creates, deletes, moves, growth and a change of table."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from runtime.memory import live_positions
from runtime.memory.layers import RowTable
from runtime.memory.proposals import ProposalIndex

NO_MEMBERS = np.zeros(0, np.int64)


@pytest.fixture(params=["ball", "every_row"])
def ball(request, monkeypatch):
    """Each test twice: ranking only the rows in the ball around the queries (from the second query on), and
    every live row."""
    monkeypatch.setattr(live_positions, "BALL_ABOVE", 0 if request.param == "ball" else 10**9)
    return request.param


def _reference(table: RowTable, q: np.ndarray, k: int) -> np.ndarray:
    """Every live row by float64 squared difference, then row id. The squares are summed by einsum, the ranking's
    definition: another order of the three additions differs in the last bit, which decides the order of near-ties
    at 1e-12 m^2 (the 1e-9 m offset below)."""
    rows = np.flatnonzero(table.alive)
    diff = table.positions[rows].astype(np.float64)[None] - q[:, None]
    d2 = np.einsum("gnj,gnj->gn", diff, diff)
    order = np.lexsort((np.broadcast_to(rows, d2.shape), d2), axis=1)[:, : min(k, rows.size)]
    return rows[order]


def _add(table: RowTable, xyz: np.ndarray) -> list[int]:
    return [table.create(np.zeros(4), p, NO_MEMBERS, 0) for p in np.asarray(xyz, np.float32)]


def _shell(centre: np.ndarray, a: float, b: float, c: float) -> np.ndarray:
    """The 48 points centre + (+-a, +-b, +-c) in every axis order: all at one distance from `centre`."""
    out = {tuple(s * v for s, v in zip(signs, perm, strict=True))
           for perm in itertools.permutations((a, b, c)) for signs in itertools.product((-1, 1), repeat=3)}
    return centre + np.array(sorted(out))


def _twice(index: ProposalIndex, table: RowTable, q: np.ndarray, k: int) -> np.ndarray:
    """The second of two queries: the first sets the ball's radius, the second is ranked in the ball (when on)."""
    index.query(table, q, k)
    return index.query(table, q, k)


def _assert_in_sync(index: ProposalIndex, table: RowTable) -> None:
    live = index.live
    rows = live.rows[: live.n]
    np.testing.assert_array_equal(np.sort(rows), np.flatnonzero(table.alive))
    np.testing.assert_array_equal(live.xyz[:, : live.n].T, table.positions[rows].astype(np.float64))


@pytest.mark.parametrize("k", [1, 2, 8])
def test_rows_at_one_place_are_answered_by_row_id(k, ball):
    """40 rows at one spot, 5 within 1 cm of it, 200 far ones: more tied rows than the prefilter keeps,
    so the lowest ids among them must come from rows it did not pick."""
    rng = np.random.default_rng(11)
    table = RowTable(4)
    _add(table, rng.uniform(20, 40, (100, 3)))
    spot = np.array([1.0, 2.0, 0.5])
    tied = _add(table, np.repeat(spot[None], 40, axis=0))
    _add(table, spot + rng.uniform(-0.01, 0.01, (5, 3)))
    _add(table, rng.uniform(20, 40, (100, 3)))
    index = ProposalIndex()
    q = np.array([spot, spot + [0.3, 0.0, 0.0], [5.0, 5.0, 5.0]])
    got = _twice(index, table, q, k)
    np.testing.assert_array_equal(got, _reference(table, q, k))
    assert got[0].tolist() == tied[:k]  # at the spot itself: distance 0, the lowest ids of the tied rows
    assert index.rebuilds == 0  # answered by the brute force, no tree


@pytest.mark.parametrize("offset_m", [0.0, 1e-9])
@pytest.mark.parametrize("k", [2, 8])
def test_ties_and_near_ties_far_from_the_origin(offset_m, k, ball):
    """48 rows at one exact distance from a point ~1700 m from the origin (offset 0: exact ties, answered by row id)
    or at distances that differ by ~1e-12 m^2 (offset 1e-9 m: below the expanded form's rounding there, ~1e-9 m^2):
    the prefilter orders them arbitrarily; the answer must still be the full float64 ranking."""
    rng = np.random.default_rng(12)
    centre = np.array([1000.0, -1000.0, 1000.0], np.float32).astype(np.float64)  # float32 grid: exact differences
    step = float(np.spacing(np.float32(1000.0)))
    table = RowTable(4)
    _add(table, centre + rng.uniform(-30, 30, (300, 3)))
    shell = _shell(centre, 300 * step, 700 * step, 1100 * step)
    _add(table, shell[rng.permutation(48)])  # row ids not in the order of the prefilter's values
    _add(table, centre + rng.uniform(-30, 30, (300, 3)))
    q = centre + np.array([[offset_m, offset_m / 3, -offset_m / 2]])
    want = _reference(table, q, k)
    got = _twice(ProposalIndex(), table, q, k)
    np.testing.assert_array_equal(got, want)
    d2 = ((table.positions[want[0]].astype(np.float64) - q) ** 2).sum(axis=1)
    assert np.ptp(d2) < 1e-9  # the case is what it says: all k answers within the prefilter's rounding


def test_random_maps_far_from_the_origin_equal_the_full_ranking(ball):
    rng = np.random.default_rng(13)
    for trial in range(20):
        table = RowTable(4)
        origin = rng.uniform(-3000, 3000, 3)
        _add(table, origin + rng.uniform(-5, 5, (int(rng.integers(30, 900)), 3)))
        q = origin + rng.uniform(-6, 6, (9, 3))
        for k in (1, 2, 8):
            np.testing.assert_array_equal(_twice(ProposalIndex(), table, q, k), _reference(table, q, k),
                                          err_msg=f"trial {trial} k {k}")


def test_the_copy_follows_creates_deletes_moves_and_growth(ball):
    """Rows created, deleted (the last slot, most of the map, a row deleted and its id reused), created and deleted
    between two queries, moved; the table grows its capacity several times: every answer equals the full ranking
    and the copy holds exactly the live rows at their positions."""
    rng = np.random.default_rng(14)
    table = RowTable(4, capacity=16)
    index = ProposalIndex()
    q = rng.uniform(-11, 11, (9, 3))
    assert index.query(table, q, 2).shape == (9, 0)  # an empty table
    _add(table, rng.uniform(-10, 10, (10, 3)))
    for step in range(80):
        if step % 20 == 10:  # most of the map at once
            for r in rng.choice(np.flatnonzero(table.alive), size=len(table) * 3 // 4, replace=False).tolist():
                table.delete(r)
        _add(table, rng.uniform(-10, 10, (int(rng.integers(0, 25)), 3)))
        live = np.flatnonzero(table.alive)
        table.delete(int(live[-1]))  # the newest row: often the last slot of the copy
        for r in rng.choice(live[:-1], size=min(len(live) - 1, int(rng.integers(0, 6))), replace=False).tolist():
            table.delete(r)
        gone = _add(table, rng.uniform(-10, 10, (2, 3)))  # created and deleted before the next query
        for r in gone:
            table.delete(r)
        reused = int(rng.choice(np.flatnonzero(table.alive)))
        table.delete(reused)
        while _add(table, rng.uniform(-10, 10, (1, 3))) != [reused]:  # the lowest free id comes first
            pass  # the same id, elsewhere
        moved = rng.choice(np.flatnonzero(table.alive), size=min(len(table), 8), replace=False)
        table.positions[moved] += rng.normal(0, 2, (moved.size, 3)).astype(np.float32)
        table.mark_moved(moved.tolist())
        for k in (1, 2, 8):
            np.testing.assert_array_equal(index.query(table, q, k), _reference(table, q, k), err_msg=f"step {step}")
        _assert_in_sync(index, table)
    assert table.capacity >= 256 and index.rebuilds == 0


def test_a_new_table_is_copied_afresh(ball):
    rng = np.random.default_rng(15)
    index = ProposalIndex()
    first, second = RowTable(4), RowTable(4)
    _add(first, rng.uniform(-5, 5, (200, 3)))
    _add(second, rng.uniform(-5, 5, (50, 3)))
    second.changed = set()  # as after a restore: nothing reported changed, every row new to the index
    q = rng.uniform(-5, 5, (4, 3))
    np.testing.assert_array_equal(index.query(first, q, 3), _reference(first, q, 3))
    np.testing.assert_array_equal(index.query(second, q, 3), _reference(second, q, 3))
    _assert_in_sync(index, second)


def test_the_tree_takes_over_on_a_large_map_and_leaves_when_it_shrinks():
    """brute_force_below=60: the tree is built once the map passes 60 rows, kept while it stays above 45 (no rebuild
    per crossing) and dropped below that; the answers equal the full ranking throughout."""
    rng = np.random.default_rng(16)
    table = RowTable(4)
    index = ProposalIndex(min_rebuild=1000, brute_force_below=60)
    q = rng.uniform(-6, 6, (5, 3))
    seen_tree = []
    for n in [*range(10, 130, 10), 80, 59, 61, 50, 59, 40, 70]:
        while len(table) < n:
            _add(table, rng.uniform(-5, 5, (1, 3)))
        while len(table) > n:
            table.delete(int(rng.choice(np.flatnonzero(table.alive))))
        np.testing.assert_array_equal(index.query(table, q, 4), _reference(table, q, 4), err_msg=f"n {n}")
        seen_tree.append(index._tree is not None)
    assert seen_tree[:6] == [False] * 6 and seen_tree[6:17] == [True] * 11  # 70..120, 80, 59, 61, 50, 59
    assert seen_tree[17:] == [False, True]  # 40: dropped; 70: a fresh tree
    assert index.rebuilds == 2


def test_a_query_beyond_the_last_ball_is_ranked_over_every_row(monkeypatch):
    """A dense cluster sets a small ball; then queries far from it (alone, and beside one in the cluster), whose
    nearest rows are tens of metres away: their k-th distance in the ball exceeds its radius, so they are ranked
    over every row, and every answer equals the full ranking."""
    monkeypatch.setattr(live_positions, "BALL_ABOVE", 0)
    rng = np.random.default_rng(17)
    table = RowTable(4)
    _add(table, rng.uniform(-1, 1, (600, 3)))
    _add(table, rng.uniform(20, 80, (30, 3)) * rng.choice([-1, 1], (30, 3)))
    index = ProposalIndex()
    near = np.array([[0.1, 0.2, 0.0], [0.4, -0.3, 0.2]])
    far = np.array([[60.0, -50.0, 10.0], [-40.0, 0.0, 0.0]])
    for q in (near, far, near, np.vstack([near[:1], far[:1]]), near + 1.5, far):
        for k in (1, 3):
            np.testing.assert_array_equal(index.query(table, q, k), _reference(table, q, k))
    assert 0.25 <= index.live.reach_m2 < np.inf  # the ball was on, its radius from the last answer


def test_a_nearer_row_outside_the_ball_is_found(monkeypatch):
    """Two queries 2 m apart after a ball of 0.5 m: the ball spans 1.5 m around their middle; the first query's
    nearest row in it is 0.8 m away, beyond the ball's radius, and a nearer one (0.7 m) lies outside it: that query
    is ranked over every row."""
    monkeypatch.setattr(live_positions, "BALL_ABOVE", 0)
    table = RowTable(4)
    rng = np.random.default_rng(18)
    _add(table, rng.uniform(-1, 1, (300, 3)))  # a dense cluster far from the queries: a small first ball
    outside, inside, other = _add(table, np.array([[9.3, 0, 0], [10.8, 0, 0], [12.1, 0, 0]]))
    index = ProposalIndex()
    index.query(table, np.zeros((1, 3)), 1)
    assert index.live.reach_m2 == 0.25
    np.testing.assert_array_equal(index.query(table, np.array([[10.0, 0, 0], [12.0, 0, 0]]), 1), [[outside], [other]])


def test_a_map_past_the_ball_threshold_through_frames_of_changes():
    """The default thresholds on a map of 3,000 instances (the ball on, no tree), frames as the memory makes them:
    segment centres a few metres apart, ~50 rows moved, some created and deleted; every answer equals the full
    ranking and the ball answered."""
    rng = np.random.default_rng(19)
    table = RowTable(4)
    _add(table, rng.uniform([0, 0, 0], [60, 60, 3], (3000, 3)))
    index = ProposalIndex()
    for step in range(25):
        live = np.flatnonzero(table.alive)
        moved = rng.choice(live, 50, replace=False)
        table.positions[moved] += rng.normal(0, 0.3, (50, 3)).astype(np.float32)
        table.mark_moved(moved.tolist())
        for r in rng.choice(np.setdiff1d(live, moved), 3, replace=False).tolist():
            table.delete(r)
        _add(table, rng.uniform([0, 0, 0], [60, 60, 3], (4, 3)))
        q = rng.uniform([5, 5, 0], [55, 55, 3]) + rng.normal(0, 1.5, (6, 3))
        for k in (2, 8):
            np.testing.assert_array_equal(index.query(table, q, k), _reference(table, q, k), err_msg=f"step {step}")
    assert len(table) > live_positions.BALL_ABOVE and index.rebuilds == 0 and np.isfinite(index.live.reach_m2)
