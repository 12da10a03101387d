"""`RowTable`: the rows of an instance or zone layer (feature, centre, members), with stable ids and a free list.

Row id = array index for the lifetime of the entry (the reference's id != row bugs, §4.4/§5, are not reproduced).
New entries take the smallest free id, as the reference's id allocation does; `seq` records creation order, which
is the token order the VLM expects (the reference's dict insertion order: new entries last, merges keep their place).
"""

from __future__ import annotations

import heapq

import numpy as np


class RowTable:
    """SoA rows: features [cap,D] float32, positions [cap,3] float32, cell codes, creation seq, member lists."""

    def __init__(self, feature_dim: int, capacity: int = 64) -> None:
        self.feature_dim = int(feature_dim)
        self.features = np.zeros((capacity, feature_dim), np.float32)
        self.positions = np.zeros((capacity, 3), np.float32)
        self.cell = np.full(capacity, -1, np.int64)
        self.seq = np.full(capacity, -1, np.int64)
        self.alive = np.zeros(capacity, bool)
        self.members: list[np.ndarray] = [np.zeros(0, np.int64) for _ in range(capacity)]
        self._free: list[int] = list(range(capacity))
        self.next_seq = 0

    @property
    def capacity(self) -> int:
        return self.alive.size

    def __len__(self) -> int:
        return int(self.alive.sum())

    def _grow(self) -> None:
        old = self.capacity
        new = max(2 * old, 16)
        self.features = np.concatenate([self.features, np.zeros((new - old, self.feature_dim), np.float32)])
        self.positions = np.concatenate([self.positions, np.zeros((new - old, 3), np.float32)])
        self.cell = np.concatenate([self.cell, np.full(new - old, -1, np.int64)])
        self.seq = np.concatenate([self.seq, np.full(new - old, -1, np.int64)])
        self.alive = np.concatenate([self.alive, np.zeros(new - old, bool)])
        self.members.extend(np.zeros(0, np.int64) for _ in range(new - old))
        for r in range(old, new):
            heapq.heappush(self._free, r)

    def create(self, feature: np.ndarray, position: np.ndarray, members: np.ndarray, cell: int) -> int:
        if not self._free:
            self._grow()
        r = heapq.heappop(self._free)
        self.features[r] = feature
        self.positions[r] = position
        self.cell[r] = cell
        self.members[r] = np.asarray(members, np.int64)
        self.seq[r] = self.next_seq
        self.next_seq += 1
        self.alive[r] = True
        return r

    def delete(self, r: int) -> None:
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
        sizes = np.array([m.size for m in self.members], np.int64)
        flat = np.concatenate(self.members) if self.members else np.zeros(0, np.int64)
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
        self.members = [flat[offs[i] : offs[i + 1]].copy() for i in range(self.alive.size)]
        self._free = [int(x) for x in st[f"{prefix}.free"]]
        heapq.heapify(self._free)
        self.next_seq = int(st[f"{prefix}.next_seq"][0])
        return self
