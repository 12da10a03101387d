"""`PatchStore`: the patch feature points as structure-of-arrays slot buffers with a free list (paper Eq. 1).

Insertion writes only the new slots (no copy of the store per step); buffers grow geometrically (amortised O(1)).
Freed slots go back to a stack and are reused lowest-first. `seq` is the insertion frame number of a slot, used for
oldest-first eviction through a FIFO of per-frame slot batches.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from runtime.half import to_float16

_GROWTH = 2.0

# (array name, dtype, trailing shape or None for feature_dim, fill value)
_FIELDS = (
    ("positions", np.float32, (3,), 0.0),
    ("theta", np.float32, (), 0.0),
    ("scale", np.float32, (), 0.0),
    ("features", np.float16, None, 0.0),
    ("instance", np.int32, (), -1),
    ("seq", np.int64, (), -1),
    ("voxel", np.int64, (), -1),
    ("alive", np.bool_, (), False),
    ("background", np.bool_, (), False),  # issue 18: the point's segment was floor/wall/ceiling
)
_OPTIONAL = {"background"}  # fields files written before them lack (left at their fill value)


class PatchStore:
    """Slot buffers for stored patch points. Slots are stable ids for the lifetime of a point."""

    def __init__(self, feature_dim: int, capacity: int = 4096) -> None:
        self.feature_dim = int(feature_dim)
        self.capacity = 0
        for name, dtype, shape, _ in _FIELDS:
            shape = (self.feature_dim,) if shape is None else shape
            setattr(self, name, np.zeros((0, *shape), dtype=dtype))
        self._free = np.zeros(0, dtype=np.int64)  # stack; top = end; lowest slot on top
        self.n_free = 0
        self.high_water = 0  # slots [0, high_water) have ever been used
        self.n_alive = 0
        self.batches: deque[tuple[int, np.ndarray]] = deque()  # (seq, slots) in insertion order
        self._batch_entries = 0  # slots held by `batches`, dead ones included (compacted in `_compact_batches`)
        self._grow(max(1, int(capacity)))

    def _grow(self, new_capacity: int) -> None:
        old = self.capacity
        for name, dtype, shape, fill in _FIELDS:
            arr = getattr(self, name)
            shape = (self.feature_dim,) if shape is None else shape
            # zero-filled fields come from calloc: the kernel maps the new tail lazily, so a doubled buffer's unused
            # half (the fp16 features are most of a slot) costs no resident memory until slots are written
            alloc = np.zeros if fill == 0 else np.empty
            if name == "features":  # one row more, never written (`features` views the first capacity): zeros
                self._features_and_zero = np.zeros((new_capacity + 1, *shape), dtype=dtype)
                new = self._features_and_zero[:new_capacity]
            else:
                new = alloc((new_capacity, *shape), dtype=dtype)
            new[:old] = arr[:old]
            if fill != 0:
                new[old:] = fill
            setattr(self, name, new)
        fresh = np.arange(new_capacity - 1, old - 1, -1, dtype=np.int64)
        self._free = np.concatenate([fresh, self._free[: self.n_free]])
        self.n_free = self._free.size
        self.capacity = new_capacity

    def features_and_zero_row(self) -> tuple[np.ndarray, int]:
        """(the feature rows and one more, that row's index): the extra row is all zeros, so one gather from this
        array lays out slots' rows and zero pads together (the instance encoder's padded batches). `features` is a
        view of the first capacity rows; one assigned from outside is copied into a fresh pair first."""
        buf = self._features_and_zero
        if self.features.base is not buf:
            buf = np.zeros((self.capacity + 1, self.feature_dim), np.float16)
            buf[: self.capacity] = self.features
            self._features_and_zero, self.features = buf, buf[: self.capacity]
        return buf, self.capacity

    def allocate(self, n: int) -> np.ndarray:
        """n free slots (lowest first), growing the buffers when the free list is short."""
        if n > self.n_free:
            self._grow(max(int(self.capacity * _GROWTH), self.capacity + n - self.n_free))
        slots = self._free[self.n_free - n : self.n_free][::-1].copy()
        self.n_free -= n
        if n:
            self.high_water = max(self.high_water, int(slots.max()) + 1)
        return slots

    def insert(
        self,
        positions: np.ndarray,
        theta: np.ndarray,
        scale: np.ndarray,
        features: np.ndarray,
        seq: int,
        feature_rows: np.ndarray | None = None,
    ) -> np.ndarray:
        """Write n points into fresh slots and record them as one age batch; returns the slots.

        `feature_rows`: the points' features are `features[feature_rows]` (float16), copied straight from `features`
        into the slots (no [n,D] temporary: at 768 wide a frame's rows are most of the insert's bytes)."""
        n = positions.shape[0]
        slots = self.allocate(n)
        at: np.ndarray | slice = slots
        if n and int(slots[-1]) - int(slots[0]) == n - 1 and bool((np.diff(slots) == 1).all()):
            at = slice(int(slots[0]), int(slots[0]) + n)  # one ascending run (the usual case): slice writes
        self.positions[at] = positions
        self.theta[at] = theta
        self.scale[at] = scale
        if feature_rows is None:
            self.features[at] = features
        elif isinstance(at, slice) and features.dtype == self.features.dtype:
            # mode="clip": the rows are valid indices, and "raise" would buffer the output
            np.take(features, feature_rows, axis=0, out=self.features[at], mode="clip")
        else:
            self.features[at] = to_float16(np.take(features, feature_rows, axis=0))
        self.instance[at] = -1
        self.background[at] = False
        self.seq[at] = seq
        self.alive[at] = True
        self.n_alive += n
        if n:
            self.batches.append((seq, slots))
            self._batch_entries += n
            if self._batch_entries > 2 * self.n_alive + 65536:
                self._compact_batches()
        return slots

    def _compact_batches(self) -> None:
        """Drop the dead slots from the age FIFO (culled points never leave it otherwise: without eviction it grew
        by one frame of slots per update, ~4.6 kB). Order is kept, so `oldest` answers the same; amortised O(1)."""
        kept: deque[tuple[int, np.ndarray]] = deque()
        total = 0
        for seq, slots in self.batches:
            live = slots[self.alive[slots] & (self.seq[slots] == seq)]
            if live.size:
                kept.append((seq, live))
                total += live.size
        self.batches, self._batch_entries = kept, total

    def release(self, slots: np.ndarray) -> None:
        """Mark slots dead and return them to the free list (slots must be alive and unique)."""
        if slots.size == 0:
            return
        self.alive[slots] = False
        self.instance[slots] = -1
        self.voxel[slots] = -1
        self.n_alive -= slots.size
        need = self.n_free + slots.size
        if need > self._free.size:
            self._free = np.concatenate([self._free[: self.n_free], np.zeros(need - self.n_free, np.int64)])
        # push highest first so the lowest freed slot ends on top of the stack
        self._free[self.n_free : need] = np.sort(slots)[::-1]
        self.n_free = need

    def oldest(self, n: int) -> np.ndarray:
        """The n oldest alive slots (by insertion batch, then slot order within the batch); consumes the FIFO."""
        out: list[np.ndarray] = []
        got = 0
        while got < n and self.batches:
            seq, slots = self.batches.popleft()
            self._batch_entries -= slots.size
            live = slots[self.alive[slots] & (self.seq[slots] == seq)]
            if live.size == 0:
                continue
            take = min(n - got, live.size)
            out.append(live[:take])
            got += take
            if take < live.size:
                self.batches.appendleft((seq, live[take:]))
                self._batch_entries += live.size - take
        return np.concatenate(out) if out else np.zeros(0, np.int64)

    def nbytes_per_slot(self) -> float:
        """Bytes of the slot buffers per slot (the store's cost per point, index excluded)."""
        total = sum(getattr(self, name).nbytes for name, *_ in _FIELDS) + self._free.nbytes
        return total / max(1, self.capacity)

    # persistence ---------------------------------------------------------------------------------
    def state(self) -> dict[str, np.ndarray]:
        """Arrays that fully describe the store (slots above high_water are empty and not saved)."""
        hw = self.high_water
        out = {f"store.{name}": getattr(self, name)[:hw] for name, *_ in _FIELDS}
        out["store.free"] = self._free[: self.n_free].copy()
        seqs = np.array([s for s, _ in self.batches], dtype=np.int64)
        sizes = np.array([b.size for _, b in self.batches], dtype=np.int64)
        flat = np.concatenate([b for _, b in self.batches]) if self.batches else np.zeros(0, np.int64)
        out["store.batch_seq"], out["store.batch_sizes"], out["store.batch_slots"] = seqs, sizes, flat
        out["store.meta"] = np.array([self.capacity, hw, self.n_alive], dtype=np.int64)
        return out

    @classmethod
    def from_state(cls, feature_dim: int, st: dict[str, np.ndarray]) -> PatchStore:
        capacity, hw, n_alive = (int(x) for x in st["store.meta"])
        self = cls(feature_dim, capacity)
        for name, *_ in _FIELDS:
            if name in _OPTIONAL and f"store.{name}" not in st:
                continue
            getattr(self, name)[:hw] = st[f"store.{name}"]
        free = st["store.free"].astype(np.int64)
        self._free = free.copy()
        self.n_free = free.size
        self.high_water, self.n_alive = hw, n_alive
        offs = np.cumsum(np.concatenate([[0], st["store.batch_sizes"]]))
        flat = st["store.batch_slots"].astype(np.int64)
        self.batches = deque(
            (int(s), flat[offs[i] : offs[i + 1]].copy()) for i, s in enumerate(st["store.batch_seq"])
        )
        self._batch_entries = int(flat.size)
        return self
