"""`RowTable`: the rows of an instance or zone layer (feature, centre, members), with stable ids and a free list.

Row id = array index for the lifetime of the entry (the reference's id != row bugs, §4.4/§5, are not reproduced).
New entries take the smallest free id, as the reference's id allocation does; `seq` records creation order, which
is the token order the VLM expects (the reference's dict insertion order: new entries last, merges keep their place).
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Iterator

import numpy as np


class MemberLists:
    """Member arrays per row, with a live count per row and lazy filtering of removed members.

    Removing points from many rows at once (`drop`) only updates counts and marks the rows stale; a stale row's
    array is filtered by `keep(row, members) -> members` the next time it is read, so a cull that touches thousands
    of instances costs one bincount instead of a Python loop. Reads always see exact, filtered arrays.
    """

    def __init__(self, capacity: int, keep: Callable[[int, np.ndarray], np.ndarray] | None = None) -> None:
        self._lists: list[np.ndarray] = [np.zeros(0, np.int64) for _ in range(capacity)]
        self.count = np.zeros(capacity, np.int64)
        self._stale: set[int] = set()
        self.keep = keep

    def __len__(self) -> int:
        return len(self._lists)

    def __getitem__(self, r: int) -> np.ndarray:
        r = int(r)
        if r in self._stale:
            self._stale.discard(r)
            if self.keep is not None:
                self._lists[r] = self.keep(r, self._lists[r])
        return self._lists[r]

    def many(self, rows: list[int], keep_many: Callable[[list[int], list[np.ndarray]], list[np.ndarray]]
             ) -> list[np.ndarray]:
        """`[self[r] for r in rows]` with the stale rows filtered in one call `keep_many(rows, members)` (the same
        arrays as `keep` row by row gives, without a numpy round per row)."""
        lists = self._lists
        stale = [r for r in rows if r in self._stale]
        if stale:
            for r, m in zip(stale, keep_many(stale, [lists[r] for r in stale]), strict=True):
                lists[r] = m
            self._stale.difference_update(stale)
        return [lists[r] for r in rows]

    def __setitem__(self, r: int, members: np.ndarray) -> None:
        r = int(r)
        self._lists[r] = members
        self.count[r] = members.size
        self._stale.discard(r)

    def __iter__(self) -> Iterator[np.ndarray]:
        return (self[r] for r in range(len(self._lists)))

    def extend(self, n: int) -> None:
        self._lists.extend(np.zeros(0, np.int64) for _ in range(n))
        self.count = np.concatenate([self.count, np.zeros(n, np.int64)])

    def drop(self, owners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Account for removed members (one entry per removed point: its row); returns (emptied, partial) rows."""
        if owners.size == 0:
            empty = np.zeros(0, np.int64)
            return empty, empty
        lost = np.bincount(owners, minlength=self.count.size)
        touched = np.flatnonzero(lost)
        self.count[touched] -= lost[touched]
        left = self.count[touched]
        emptied, partial = touched[left == 0], touched[left > 0]
        self._stale.update(partial.tolist())
        return emptied, partial


class RowTable:
    """SoA rows: features [cap,D] float32, positions [cap,3] float32, cell codes, creation seq, member lists."""

    def __init__(self, feature_dim: int, capacity: int = 64) -> None:
        self.feature_dim = int(feature_dim)
        self.features = np.zeros((capacity, feature_dim), np.float32)
        self.positions = np.zeros((capacity, 3), np.float32)
        self.cell = np.full(capacity, -1, np.int64)
        self.seq = np.full(capacity, -1, np.int64)
        self.alive = np.zeros(capacity, bool)
        self.members = MemberLists(capacity)
        self._free: list[int] = list(range(capacity))
        self.next_seq = 0
        self.n_live = 0
        self.by_cell: dict[int, set[int]] = {}  # cell code -> live rows in it
        self.changed: set[int] = set()  # rows created, deleted or moved since a consumer last cleared it

    def _index_cell(self, r: int, cell: int) -> None:
        self.by_cell.setdefault(int(cell), set()).add(r)

    def _unindex_cell(self, r: int) -> None:
        rows = self.by_cell.get(int(self.cell[r]))
        if rows is not None:
            rows.discard(r)
            if not rows:
                del self.by_cell[int(self.cell[r])]

    @property
    def capacity(self) -> int:
        return self.alive.size

    def __len__(self) -> int:
        return self.n_live

    def _grow(self) -> None:
        old = self.capacity
        new = max(2 * old, 16)
        self.features = np.concatenate([self.features, np.zeros((new - old, self.feature_dim), np.float32)])
        self.positions = np.concatenate([self.positions, np.zeros((new - old, 3), np.float32)])
        self.cell = np.concatenate([self.cell, np.full(new - old, -1, np.int64)])
        self.seq = np.concatenate([self.seq, np.full(new - old, -1, np.int64)])
        self.alive = np.concatenate([self.alive, np.zeros(new - old, bool)])
        self.members.extend(new - old)
        for r in range(old, new):
            heapq.heappush(self._free, r)

    def create(self, feature: np.ndarray, position: np.ndarray, members: np.ndarray, cell: int) -> int:
        if not self._free:
            self._grow()
        r = heapq.heappop(self._free)
        self.features[r] = feature
        self.positions[r] = position
        self.cell[r] = cell
        self._index_cell(r, cell)
        self.members[r] = np.asarray(members, np.int64)
        self.seq[r] = self.next_seq
        self.next_seq += 1
        self.alive[r] = True
        self.n_live += 1
        self.changed.add(r)
        return r

    def set_cell(self, r: int, cell: int) -> None:
        """Move a live row to another cell (keeps `by_cell` in step)."""
        if int(self.cell[r]) != int(cell):
            self._unindex_cell(r)
            self.cell[r] = cell
            self._index_cell(r, cell)

    def mark_moved(self, rows: list[int]) -> None:
        """Record that these rows' positions were rewritten (for spatial indexes over the table)."""
        self.changed.update(int(r) for r in rows)

    def rows_in_cell(self, cell: int) -> np.ndarray:
        """Live rows of a cell in creation order."""
        rows = self.by_cell.get(int(cell))
        if not rows:
            return np.zeros(0, np.int64)
        out = np.fromiter(rows, np.int64, len(rows))
        return out[np.argsort(self.seq[out], kind="stable")]

    def delete(self, r: int) -> None:
        self._unindex_cell(r)
        self.n_live -= 1
        self.changed.add(r)
        self.alive[r] = False
        self.features[r] = 0.0
        self.positions[r] = 0.0
        self.cell[r] = -1
        self.seq[r] = -1
        self.members[r] = np.zeros(0, np.int64)
        heapq.heappush(self._free, r)

    def live_rows(self) -> np.ndarray:
        """Live row ids in creation order (the token order)."""
        rows = np.flatnonzero(self.alive)
        return rows[np.argsort(self.seq[rows], kind="stable")]

    # persistence ---------------------------------------------------------------------------------
    def state(self, prefix: str) -> dict[str, np.ndarray]:
        members = list(self.members)  # filters stale rows first
        sizes = np.array([m.size for m in members], np.int64)
        flat = np.concatenate(members) if members else np.zeros(0, np.int64)
        return {
            f"{prefix}.features": self.features,
            f"{prefix}.positions": self.positions,
            f"{prefix}.cell": self.cell,
            f"{prefix}.seq": self.seq,
            f"{prefix}.alive": self.alive,
            f"{prefix}.member_sizes": sizes,
            f"{prefix}.member_flat": flat.astype(np.int64),
            f"{prefix}.free": np.array(sorted(self._free), np.int64),
            f"{prefix}.next_seq": np.array([self.next_seq], np.int64),
        }

    @classmethod
    def from_state(cls, feature_dim: int, st: dict[str, np.ndarray], prefix: str) -> RowTable:
        self = cls(feature_dim, 0)
        self.features = st[f"{prefix}.features"].astype(np.float32).copy()
        self.positions = st[f"{prefix}.positions"].astype(np.float32).copy()
        self.cell = st[f"{prefix}.cell"].astype(np.int64).copy()
        self.seq = st[f"{prefix}.seq"].astype(np.int64).copy()
        self.alive = st[f"{prefix}.alive"].astype(bool).copy()
        offs = np.cumsum(np.concatenate([[0], st[f"{prefix}.member_sizes"]])).astype(np.int64)
        flat = st[f"{prefix}.member_flat"].astype(np.int64)
        self.members = MemberLists(self.alive.size)
        for i in range(self.alive.size):
            self.members[i] = flat[offs[i] : offs[i + 1]].copy()
        self.n_live = int(self.alive.sum())
        for r in np.flatnonzero(self.alive).tolist():
            self._index_cell(r, int(self.cell[r]))
        self._free = [int(x) for x in st[f"{prefix}.free"]]
        heapq.heapify(self._free)
        self.next_seq = int(st[f"{prefix}.next_seq"][0])
        return self
