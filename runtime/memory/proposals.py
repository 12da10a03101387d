"""`ProposalIndex`: exact K-nearest instance search for the merge proposals (reference §4.3 proposals).

Up to `brute_force_below` live rows (100k: the Scout's 5e5-point bound keeps ~3k instances), every answer comes
from a brute force over a contiguous float64 copy of the live centres (`LivePositions`, kept in step from the
table's `changed` set): a matrix-product prefilter whose candidates are re-ranked exactly, over the rows in a ball
around the frame's queries once the map has more than 2,000 of them. Its cost is flat from frame to frame; a
KD-tree's is not. Measured (docs/memory-update.md, CPU time, under load): at 5,400 rows and ~50 moved a frame (the
paper profile's re-encodes) the tree's answer cost 0.65 ms p50 / 1.8 ms p95, against 0.23 / 0.34 ms; at 100k rows
5.0 / 9.2 ms against 0.43 / 0.59. Only a map that barely changes favours the tree (100k rows, creations only: 0.24
ms against ~0.36), and then a rebuild costs 1.5 ms at 5,400 rows, 6.5 at 20k and 39 at 100k.

Above that, a scipy cKDTree is built over a snapshot of the centres and reused; rows created, deleted or moved since
(the changed set) are left out of the tree's answers and ranked with it at their current positions. The tree is
rebuilt once that set outgrows `rebuild_fraction` of the snapshot (amortised O(log N) per query); while the changed
rows exceed a tenth of the live ones (`BRUTE_FORCE_DIRTY_SHARE`) the brute force answers instead (the tree would be
asked for k + all of them). Both paths rank by the same float64 squared distance, ties broken by row id, so the
answer equals a brute-force K-NN over all live instances.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from runtime.memory.layers import RowTable
from runtime.memory.live_positions import LivePositions, exact_d2, rank

# the tree's answer grows by ~1.3 us per changed row (9 queries); ranking every live row costs about as much once the
# changed rows exceed 1/10 of the live rows
BRUTE_FORCE_DIRTY_SHARE = 10
# up to this many live rows, the brute force (docs/memory-update.md, "Merge proposals without tree rebuilds")
BRUTE_FORCE_BELOW = 100_000


class ProposalIndex:
    """K nearest live rows of a `RowTable` to query points, exact: brute force on a synced copy, a tree when large."""

    def __init__(self, min_rebuild: int = 256, rebuild_fraction: float = 0.1,
                 brute_force_below: int = BRUTE_FORCE_BELOW) -> None:
        self.brute_force_below = int(brute_force_below)  # up to this many live rows, no tree
        self.min_rebuild = int(min_rebuild)
        self.rebuild_fraction = float(rebuild_fraction)
        self.live = LivePositions()
        self._tree: cKDTree | None = None
        self._rows = np.zeros(0, np.int64)  # snapshot rows, in tree order
        self._in_snap = np.zeros(0, bool)  # by row id: part of the snapshot
        self._dirty: set[int] = set()
        self.rebuilds = 0

    def _sync(self, table: RowTable) -> bool:
        """Bring the copy (and the tree's changed set) up to date; True when the tree answers."""
        changed, table.changed = table.changed, set()
        if table is not self.live.table:  # a new table: nothing of the old one's snapshot applies
            self._tree, self._dirty = None, set()
        self.live.update(table, changed)
        # the tree is kept until the map shrinks well below the threshold (no rebuild per crossing)
        keep = self._tree is not None and 4 * len(table) > 3 * self.brute_force_below
        if len(table) <= self.brute_force_below and not keep:
            self._tree, self._dirty = None, set()
            return False
        self._dirty |= changed
        limit = max(self.min_rebuild, int(self.rebuild_fraction * self._rows.size))
        if self._tree is None or len(self._dirty) > limit:
            self._rows = self.live.rows[: self.live.n].copy()
            self._in_snap = np.zeros(table.capacity, bool)
            self._in_snap[self._rows] = True
            # a copy: the tree keeps (does not copy) a contiguous float64 array, and the live one changes under it
            self._tree = cKDTree(self.live.xyz[:, : self.live.n].T.copy()) if self._rows.size else None
            self._dirty = set()
            self.rebuilds += 1
        return True

    def query(self, table: RowTable, points: np.ndarray, k: int) -> np.ndarray:
        """[G, min(k, live)] rows nearest to each point, nearest first (ties: lower row first)."""
        use_tree = self._sync(table)
        n_live = len(table)
        k_eff = min(int(k), n_live)
        g = points.shape[0]
        if k_eff == 0 or g == 0:
            return np.zeros((g, k_eff), np.int64)
        q = np.asarray(points, np.float64)
        if not use_tree or BRUTE_FORCE_DIRTY_SHARE * len(self._dirty) > n_live:
            return self.live.nearest(table, q, k_eff)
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
        cand = np.concatenate(parts, axis=1)
        return rank(cand, exact_d2(table, q, cand), k_eff)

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
