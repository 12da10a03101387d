"""`ProposalIndex`: exact K-nearest instance search that keeps its KD-tree between frames (reference §4.3 proposals).

Rebuilding a tree over every instance on every frame makes the instance step grow with the whole map. Here the tree
is built over a snapshot of the instance centres and reused; rows created, deleted or moved since (the table's
`changed` set) are left out of the tree's answers and searched by brute force at their current positions. The
tree is rebuilt once that set outgrows `rebuild_fraction` of the snapshot (amortised O(log N) per query). Up to
`brute_force_below` live rows, or while the changed rows exceed a tenth of the live ones
(`BRUTE_FORCE_DIRTY_SHARE`), every row is ranked directly (the tree's bookkeeping costs more than that).
Candidates from both parts are ranked by the same float64 squared distance, ties broken by row id, so the answer
equals a brute-force K-NN over all live instances.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from runtime.memory.layers import RowTable

# ranking every live row (a partition over G x N distances) costs about as much as the tree's answer once the rows
# changed since the last rebuild exceed 1/10 of the live rows (9 queries over 560 rows, measured: ~120 us either way
# at 60 changed rows; the tree's answer grows by ~1.3 us per changed row, 180 us at 130)
BRUTE_FORCE_DIRTY_SHARE = 10


class ProposalIndex:
    """K nearest live rows of a `RowTable` to query points, exact, with a tree reused across frames."""

    def __init__(self, min_rebuild: int = 256, rebuild_fraction: float = 0.1, brute_force_below: int = 64) -> None:
        self.brute_force_below = int(brute_force_below)  # up to this many live rows, every row is a candidate
        self.min_rebuild = int(min_rebuild)
        self.rebuild_fraction = float(rebuild_fraction)
        self._tree: cKDTree | None = None
        self._rows = np.zeros(0, np.int64)  # snapshot rows, in tree order
        self._in_snap = np.zeros(0, bool)  # by row id: part of the snapshot
        self._dirty: set[int] = set()
        self.rebuilds = 0

    def _sync(self, table: RowTable) -> None:
        if table.changed:
            self._dirty |= table.changed
            table.changed = set()
        limit = max(self.min_rebuild, int(self.rebuild_fraction * self._rows.size))
        if self._tree is None or len(self._dirty) > limit:
            self._rows = np.flatnonzero(table.alive)
            self._in_snap = np.zeros(table.capacity, bool)
            self._in_snap[self._rows] = True
            self._tree = cKDTree(table.positions[self._rows].astype(np.float64)) if self._rows.size else None
            self._dirty = set()
            self.rebuilds += 1

    def query(self, table: RowTable, points: np.ndarray, k: int) -> np.ndarray:
        """[G, min(k, live)] rows nearest to each point, nearest first (ties: lower row first)."""
        self._sync(table)
        n_live = len(table)
        k_eff = min(int(k), n_live)
        g = points.shape[0]
        if k_eff == 0 or g == 0:
            return np.zeros((g, k_eff), np.int64)
        q = np.asarray(points, np.float64)
        # a small map, or one where the rows changed since the tree was built are a large share of it (the tree is
        # then asked for k + that many neighbours, and those rows ranked on top): ranking every live row is cheaper
        if n_live <= self.brute_force_below or BRUTE_FORCE_DIRTY_SHARE * len(self._dirty) > n_live:
            return self._nearest(table, q, np.broadcast_to(np.flatnonzero(table.alive), (g, n_live)), k_eff)
        dirty = np.fromiter(self._dirty, np.int64, len(self._dirty))
        dirty_live = np.sort(dirty[table.alive[dirty]])
        parts = [np.broadcast_to(dirty_live, (g, dirty_live.size))]
        if self._tree is not None:
            # ask for enough neighbours that k clean ones remain after dropping the snapshot's dirty rows
            stale = dirty[dirty < self._in_snap.size]
            n_stale = int(self._in_snap[stale].sum())
            k_tree = min(self._rows.size, k_eff + n_stale)
            rows = self._tree_candidates(q, k_tree)
            if n_stale:
                rows = np.where(np.isin(rows, stale), -1, rows)
            parts.append(rows)
        return self._nearest(table, q, np.concatenate(parts, axis=1), k_eff)

    def _tree_candidates(self, q: np.ndarray, k_tree: int) -> np.ndarray:
        """[G, >= k_tree] snapshot rows (-1 = padding): the tree's k_tree nearest, and for a query whose k_tree-th
        distance is tied with the next one (within rounding), every row at that distance, so that the final ranking
        by row id among equal distances sees all of them (the tree picks among ties arbitrarily)."""
        g = q.shape[0]
        k_ask = min(self._rows.size, k_tree + 1)
        dist, nn = self._tree.query(q, k=k_ask)
        dist, nn = np.asarray(dist).reshape(g, k_ask), np.asarray(nn).reshape(g, k_ask)
        if k_ask == k_tree:  # every snapshot row was returned
            return self._rows[nn]
        edge = dist[:, k_tree - 1]
        reach = edge + edge * 1e-9 + 1e-12
        tied = np.flatnonzero(dist[:, k_tree] <= reach)
        if tied.size == 0:
            return self._rows[nn[:, :k_tree]]
        balls = {int(i): self._tree.query_ball_point(q[i], float(reach[i])) for i in tied.tolist()}
        out = np.full((g, max(k_tree, *(len(b) for b in balls.values()))), -1, np.int64)
        out[:, :k_tree] = self._rows[nn[:, :k_tree]]
        for i, ball in balls.items():
            out[i] = -1
            out[i, : len(ball)] = self._rows[np.asarray(ball, np.int64)]
        return out

    @staticmethod
    def _nearest(table: RowTable, q: np.ndarray, cand: np.ndarray, k_eff: int) -> np.ndarray:
        """The k_eff candidates (rows, -1 = none) nearest each query: float64 squared distance, then row id."""
        safe = np.maximum(cand, 0)
        diff = np.take(table.positions, safe, axis=0).astype(np.float64) - q[:, None, :]  # take: faster than [safe]
        d2 = np.where(cand >= 0, np.einsum("gcj,gcj->gc", diff, diff), np.inf)
        if cand.shape[1] > 4 * k_eff:  # the k_eff nearest by a partition; sorted only among themselves
            part = np.argpartition(d2, k_eff - 1, axis=1)[:, :k_eff]
            kth = np.take_along_axis(d2, part, axis=1).max(axis=1)
            if ((d2 <= kth[:, None]).sum(axis=1) == k_eff).all():  # no tie at the k-th distance: the same set
                cand, d2 = np.take_along_axis(cand, part, axis=1), np.take_along_axis(d2, part, axis=1)
        order = np.lexsort((cand, d2), axis=1)[:, :k_eff]
        return np.take_along_axis(cand, order, axis=1)
