"""`LivePositions`: a contiguous float64 copy of a `RowTable`'s live positions, and an exact K-NN over it.

The copy is kept in step from the rows the table reports changed (created, deleted, moved): one write per changed
row, never a copy of the whole table per frame. Deleted rows leave by swapping the last rows into their slots, so
the live rows stay packed at the front and a query touches no dead row.

The K-NN ranks the live rows (on a large map only those in a ball around the frame's queries, see `_ball`) by
the expanded form `|p|^2 - 2 q.p` (three multiply-adds over [G,N] into a reused buffer, and a partition), which
loses precision far from the origin; it is only a prefilter. Its candidates are re-ranked by the exact float64
squared difference, and the answer is certified: every row whose prefilter value is within a rigorous rounding
bound of the exact k-th distance is a candidate (a query where one is not gets all such rows), so exact and near
ties at the k-th place are resolved by row id as a full brute force does.
"""

from __future__ import annotations

import numpy as np

from runtime.memory.layers import RowTable

_EPS = float(np.finfo(np.float64).eps)
# the prefilter's error is below ~4 ulp of |p|^2 + 2|q||p| and the exact distance's ~6 ulp of itself (float64,
# any summation order); 32 eps = 64 ulp of their sum leaves more than a factor 8 for the rounding of the bound
_SLACK = 32.0 * _EPS
# above this many live rows a query ranks only the rows in a ball around the frame's queries (one cheap pass over
# every row instead of a [G,N] prefilter and partition): measured, docs/memory-update.md
BALL_ABOVE = 2000
MIN_REACH_M2 = 0.25  # the ball's squared radius is at least this, and 4x the last answer's largest k-th distance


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
        self._acc = np.zeros(0, np.float64)  # the ball's pass: squared distances to the queries' mean, a term
        self._tmp = np.zeros(0, np.float64)
        self.reach_m2 = np.inf  # the ball's squared radius for the next query (inf: every row)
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
        self.reach_m2 = np.inf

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

    def nearest(self, table: RowTable, q: np.ndarray, k_eff: int) -> np.ndarray:
        """[G, k_eff] live rows nearest each query (float64 [G,3]), nearest first, ties by lower row: exact.

        On a large map only the rows in a ball around the queries are ranked, its radius from the last answer's
        k-th distances: a query whose k-th distance in the ball exceeds the radius it was built for is ranked over
        every row again (see `_ball`)."""
        n, g = self.n, q.shape[0]
        out, kth, redo = np.zeros((g, k_eff), np.int64), np.full(g, np.inf), np.arange(g)
        if n > BALL_ABOVE and np.isfinite(self.reach_m2):
            sel = self._ball(q, self.reach_m2)
            if sel.size >= k_eff:
                out, kth = self._among(table, q, k_eff, self.xyz[:, sel], self.sq[sel], self.rows[sel])
                redo = np.flatnonzero(~(kth <= self.reach_m2))  # (NaN-safe) the ball may miss a nearer row
        if redo.size:
            full = slice(0, n)
            out[redo], kth[redo] = self._among(table, q[redo], k_eff, self.xyz[:, full], self.sq[full],
                                               self.rows[full])
        top = float(kth.max())
        self.reach_m2 = max(4.0 * top, MIN_REACH_M2) if np.isfinite(top) else np.inf
        return out

    def _ball(self, q: np.ndarray, reach_m2: float) -> np.ndarray:
        """Slots of the rows that can be within `reach_m2` (squared distance) of some query, rounding included.

        A row within reach of query i is within sqrt(reach) + |q_i - c| of the queries' mean c: one pass over the
        live rows (squared distance to c), not one per query. Ranking only these rows is exact for every query
        whose k-th distance among them is within reach: then its k nearest rows, and any tied with them, are too."""
        n = self.n
        if self._acc.size < n:
            self._acc, self._tmp = np.zeros(2 * n, np.float64), np.zeros(2 * n, np.float64)
        acc, tmp = self._acc[:n], self._tmp[:n]
        c = q.mean(axis=0)
        h = float(np.sqrt(_col_sq((q - c).T).max()))
        np.subtract(self.xyz[0, :n], c[0], out=acc)
        acc *= acc
        for j in (1, 2):
            np.subtract(self.xyz[j, :n], c[j], out=tmp)
            tmp *= tmp
            acc += tmp
        # the distances carry a relative error of a few ulp: 1e-9 covers it many times over
        return np.flatnonzero(acc <= (np.sqrt(reach_m2) + h) ** 2 * (1.0 + 1e-9))

    def _among(self, table: RowTable, q: np.ndarray, k_eff: int, xyz: np.ndarray, sq: np.ndarray, rows: np.ndarray,
               margin: int = 8) -> tuple[np.ndarray, np.ndarray]:
        """The k_eff nearest of `rows` (positions xyz [3,S], |xyz|^2 sq) to each query, and each query's k-th exact
        squared distance; S >= k_eff."""
        s, g = rows.size, q.shape[0]
        m = 2 * k_eff + margin  # prefilter candidates per query
        if m >= s:  # every row is a candidate
            cand = np.broadcast_to(rows, (g, s))
            d2 = exact_d2(table, q, cand)
            order = np.lexsort((cand, d2), axis=1)
            return np.take_along_axis(cand, order[:, :k_eff], axis=1), np.take_along_axis(
                d2, order[:, k_eff - 1 : k_eff], axis=1)[:, 0]
        if self._e.size < g * s:
            self._e, self._term = np.zeros(2 * g * s, np.float64), np.zeros(2 * g * s, np.float64)
        e, term = self._e[: g * s].reshape(g, s), self._term[: g * s].reshape(g, s)
        a = q * -2.0  # e = |p|^2 - 2 q.p = |p - q|^2 - |q|^2, to rounding
        np.multiply(a[:, 0:1], xyz[0], out=e)
        e += np.multiply(a[:, 1:2], xyz[1], out=term)
        e += np.multiply(a[:, 2:3], xyz[2], out=term)
        e += sq
        part = np.argpartition(e, m, axis=1)  # [:, :m] the m smallest, [:, m] the smallest of the rest
        cand = rows[part[:, :m]]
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
            inside = rows[np.flatnonzero(e[i] <= reach[i])]
            if inside.size < k_eff:  # non-finite positions: rank them all, as a full brute force does
                inside = rows
            d2_i = exact_d2(table, q[i : i + 1], inside[None])
            order_i = np.lexsort((inside[None], d2_i), axis=1)[0]
            out[i], kth[i] = inside[order_i[:k_eff]], d2_i[0, order_i[k_eff - 1]]
        return out, kth
