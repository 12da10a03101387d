"""`ProposalIndex`: exact K-nearest instance search that keeps its KD-tree between frames (reference §4.3 proposals).

Rebuilding a tree over every instance on every frame makes the instance step grow with the whole map. Here the tree
is built over a snapshot of the instance centres and reused; rows created, deleted or moved since (the table's
`changed` set) are left out of the tree's answers and searched by brute force at their current positions. The
tree is rebuilt once that set outgrows `rebuild_fraction` of the snapshot (amortised O(log N) per query).
Candidates from both parts are ranked by the same float64 squared distance, ties broken by row id, so the answer
equals a brute-force K-NN over all live instances.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from runtime.memory.layers import RowTable


class ProposalIndex:
    """K nearest live rows of a `RowTable` to query points, exact, with a tree reused across frames."""

    def __init__(self, min_rebuild: int = 256, rebuild_fraction: float = 0.1) -> None:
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
        dirty = np.fromiter(self._dirty, np.int64, len(self._dirty))
        dirty_live = np.sort(dirty[table.alive[dirty]])
        parts = [np.broadcast_to(dirty_live, (g, dirty_live.size))]
        if self._tree is not None:
            # ask for enough neighbours that k clean ones remain after dropping the snapshot's dirty rows
            stale = dirty[dirty < self._in_snap.size]
            n_stale = int(self._in_snap[stale].sum())
            k_tree = min(self._rows.size, k_eff + n_stale)
            _, nn = self._tree.query(q, k=k_tree)
            rows = self._rows[np.asarray(nn).reshape(g, k_tree)]
            if n_stale:
                rows = np.where(np.isin(rows, stale), -1, rows)
            parts.append(rows)
        cand = np.concatenate(parts, axis=1)
        safe = np.maximum(cand, 0)
        diff = table.positions[safe].astype(np.float64) - q[:, None, :]
        d2 = np.where(cand >= 0, np.einsum("gcj,gcj->gc", diff, diff), np.inf)
        order = np.lexsort((cand, d2), axis=1)[:, :k_eff]
        return np.take_along_axis(cand, order, axis=1)
