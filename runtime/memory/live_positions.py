"""`LivePositions`: a contiguous float64 copy of a `RowTable`'s live positions, and an exact K-NN over it.

The copy is kept in step from the rows the table reports changed (created, deleted, moved): one write per changed
row, never a copy of the whole table per frame. Deleted rows leave by swapping the last rows into their slots, so
the live rows stay packed at the front and a query touches no dead row.

The K-NN ranks every live row by the expanded form `|p|^2 - 2 q.p` (three multiply-adds over [G,N] into a reused
buffer, and a partition), which loses precision far from the origin; it is only a prefilter. Its candidates are
re-ranked by the exact float64 squared difference, and the answer is certified: every row whose prefilter value is
within a rigorous rounding bound of the exact k-th distance is a candidate (a query where one is not gets all such
rows), so exact and near ties at the k-th place are resolved by row id as a full brute force does.
"""

from __future__ import annotations

import numpy as np

from runtime.memory.layers import RowTable

_EPS = float(np.finfo(np.float64).eps)
# the prefilter's error is below ~4 ulp of |p|^2 + 2|q||p| and the exact distance's ~6 ulp of itself (float64,
# any summation order); 32 eps = 64 ulp of their sum leaves more than a factor 8 for the rounding of the bound
_SLACK = 32.0 * _EPS


def _col_sq(xyz: np.ndarray) -> np.ndarray:
    """|x|^2 of each column of [3,N]."""
    return xyz[0] * xyz[0] + xyz[1] * xyz[1] + xyz[2] * xyz[2]


def exact_d2(table: RowTable, q: np.ndarray, cand: np.ndarray) -> np.ndarray:
    """[G,C] float64 squared distance of candidate rows (-1 = none: inf) to each query: the ranking's distance."""
    safe = np.maximum(cand, 0)
    diff = np.take(table.positions, safe, axis=0).astype(np.float64) - q[:, None, :]  # take: faster than [safe]
    return np.where(cand >= 0, np.einsum("gcj,gcj->gc", diff, diff), np.inf)


def rank(cand: np.ndarray, d2: np.ndarray, k_eff: int) -> np.ndarray:
    """The k_eff candidates nearest each query, nearest first: by distance, then row id."""
    if cand.shape[1] > 4 * k_eff:  # the k_eff nearest by a partition; sorted only among themselves
        part = np.argpartition(d2, k_eff - 1, axis=1)[:, :k_eff]
        kth = np.take_along_axis(d2, part, axis=1).max(axis=1)
        if ((d2 <= kth[:, None]).sum(axis=1) == k_eff).all():  # no tie at the k-th distance: the same set
            cand, d2 = np.take_along_axis(cand, part, axis=1), np.take_along_axis(d2, part, axis=1)
    order = np.lexsort((cand, d2), axis=1)[:, :k_eff]
    return np.take_along_axis(cand, order, axis=1)


class LivePositions:
    """Live rows of one `RowTable` packed into slots 0..n-1: float64 xyz (by column), |xyz|^2, the row of each slot."""

    def __init__(self) -> None:
        self.table: RowTable | None = None
        self.n = 0
        self.xyz = np.zeros((3, 0), np.float64)  # [3, cap]: a query's terms are whole contiguous rows
        # the prefilter's [G,N] values and a product term: reused, since a fresh array of that size costs more in
        # page faults than the arithmetic (0.3 ms against 0.05 at 9 x 5,400, measured)
        self._e = np.zeros(0, np.float64)
        self._term = np.zeros(0, np.float64)
        self.sq = np.zeros(0, np.float64)
        self.rows = np.zeros(0, np.int64)  # by slot: its row
        self.slot = np.zeros(0, np.int64)  # by row: its slot, -1 = not live
        self.max_sq = 0.0  # >= every live |xyz|^2 (only raised between resets: an upper bound is enough)

    def reset(self, table: RowTable) -> None:
        """Copy every live row of `table` (a new table, or one whose changes were not all reported)."""
        rows = np.flatnonzero(table.alive)
        self.table, self.n = table, rows.size
        self._alloc(max(16, 2 * rows.size))
        self.rows[: self.n] = rows
        self.slot = np.full(table.capacity, -1, np.int64)
        self.slot[rows] = np.arange(self.n)
        self.xyz[:, : self.n] = table.positions[rows].T
        self.sq[: self.n] = _col_sq(self.xyz[:, : self.n])
        self.max_sq = float(self.sq[: self.n].max(initial=0.0))

    def _alloc(self, cap: int) -> None:
        n = min(self.n, self.rows.size)
        xyz, sq, rows = np.zeros((3, cap), np.float64), np.zeros(cap, np.float64), np.full(cap, -1, np.int64)
        xyz[:, :n], sq[:n], rows[:n] = self.xyz[:, :n], self.sq[:n], self.rows[:n]
        self.xyz, self.sq, self.rows = xyz, sq, rows

    def update(self, table: RowTable, changed: set[int]) -> None:
        """Apply the rows created, deleted or moved since the last update (the table's `changed` set)."""
        if table is not self.table:
            self.reset(table)
            return
        if not changed:
            return
        if self.slot.size < table.capacity:  # the table grew
            self.slot = np.concatenate([self.slot, np.full(table.capacity - self.slot.size, -1, np.int64)])
        ch = np.fromiter(changed, np.int64, len(changed))
        alive = table.alive[ch]
        gone = ch[~alive]
        self._remove(gone[self.slot[gone] >= 0])
        live = ch[alive]
        self._append(live[self.slot[live] < 0])
        at = self.slot[live]
        self.xyz[:, at] = table.positions[live].T
        self.sq[at] = _col_sq(self.xyz[:, at])
        if at.size:
            self.max_sq = max(self.max_sq, float(self.sq[at].max()))

    def _remove(self, rows: np.ndarray) -> None:
        if rows.size == 0:
            return
        slots = self.slot[rows]
        self.slot[rows] = -1
        n_new = self.n - rows.size
        holes = slots[slots < n_new]
        leaving_tail = np.zeros(rows.size, bool)  # tail slots n_new..n-1 that are themselves removed
        leaving_tail[slots[slots >= n_new] - n_new] = True
        movers = np.arange(n_new, self.n)[~leaving_tail]  # as many as holes
        self.xyz[:, holes], self.sq[holes], self.rows[holes] = self.xyz[:, movers], self.sq[movers], self.rows[movers]
        self.slot[self.rows[holes]] = holes
        self.rows[n_new : self.n] = -1
        self.n = n_new

    def _append(self, rows: np.ndarray) -> None:
        if rows.size == 0:
            return
        if self.n + rows.size > self.rows.size:
            self._alloc(2 * (self.n + rows.size))
        at = np.arange(self.n, self.n + rows.size)
        self.rows[at] = rows
        self.slot[rows] = at
        self.n += rows.size

    def nearest(self, table: RowTable, q: np.ndarray, k_eff: int, margin: int = 8) -> np.ndarray:
        """[G, k_eff] live rows nearest each query (float64 [G,3]), nearest first, ties by lower row: exact."""
        n, g = self.n, q.shape[0]
        m = 2 * k_eff + margin  # prefilter candidates per query
        if m >= n:  # every live row is a candidate
            cand = np.broadcast_to(self.rows[:n], (g, n))
            return rank(cand, exact_d2(table, q, cand), k_eff)
        if self._e.size < g * n:
            self._e, self._term = np.zeros(2 * g * n, np.float64), np.zeros(2 * g * n, np.float64)
        e, term = self._e[: g * n].reshape(g, n), self._term[: g * n].reshape(g, n)
        a = q * -2.0  # e = |p|^2 - 2 q.p = |p - q|^2 - |q|^2, to rounding
        np.multiply(a[:, 0:1], self.xyz[0, :n], out=e)
        e += np.multiply(a[:, 1:2], self.xyz[1, :n], out=term)
        e += np.multiply(a[:, 2:3], self.xyz[2, :n], out=term)
        e += self.sq[:n]
        part = np.argpartition(e, m, axis=1)  # [:, :m] the m smallest, [:, m] the smallest of the rest
        cand = self.rows[part[:, :m]]
        diff = np.take(table.positions, cand, axis=0).astype(np.float64) - q[:, None, :]
        d2 = np.einsum("gcj,gcj->gc", diff, diff)  # as exact_d2 (every candidate is a live row)
        order = np.lexsort((cand, d2), axis=1)  # [G, m]: a few dozen each, a sort is cheaper than partitions
        kth = np.take_along_axis(d2, order[:, k_eff - 1 : k_eff], axis=1)[:, 0]
        qn2 = _col_sq(q.T)
        reach = kth - qn2 + _SLACK * (self.max_sq + 2.0 * np.sqrt(qn2 * self.max_sq) + qn2 + kth)
        out = np.take_along_axis(cand, order[:, :k_eff], axis=1)
        # a row outside the candidates within reach could be at the k-th exact distance or nearer: a tie or
        # near-tie at the edge of the candidates; that query gets every row within reach
        for i in np.flatnonzero(np.take_along_axis(e, part[:, m : m + 1], axis=1)[:, 0] <= reach).tolist():
            inside = self.rows[np.flatnonzero(e[i] <= reach[i])]
            if inside.size < k_eff:  # non-finite positions: rank them all, as a full brute force does
                inside = self.rows[:n]
            out[i] = rank(inside[None], exact_d2(table, q[i : i + 1], inside[None]), k_eff)[0]
        return out
