"""`VoxelIndex`: a hash of coarse voxel cells -> slots, so culling touches only points that can lie in the view.

A point lives in the bucket of `floor(p / voxel_m)`. For a frame, the voxels whose bounding sphere meets the culling
frustum (side planes, near 0, far Delta) are enumerated inside the frustum's bounding box and only their points are
projected: the cost grows with the points near the view, not with the size of the map. Buckets are kept exact
(removal filters the touched buckets right away), so a slot appears at most once.
"""

from __future__ import annotations

from functools import lru_cache
from itertools import repeat

import numpy as np

_BITS = 21
_OFF = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1


def voxel_codes(ijk: np.ndarray) -> np.ndarray:
    """Pack integer voxel coordinates [N,3] into int64 keys (range +-2^20 voxels per axis)."""
    ijk = ijk.astype(np.int64) + _OFF
    return (ijk[:, 0] << (2 * _BITS)) | (ijk[:, 1] << _BITS) | ijk[:, 2]


def decode_voxel_codes(codes: np.ndarray) -> np.ndarray:
    codes = np.asarray(codes, dtype=np.int64)
    return np.stack([(codes >> (2 * _BITS)) & _MASK, (codes >> _BITS) & _MASK, codes & _MASK], axis=1) - _OFF


_MAX_SLOT = 2**31 - 1  # slots are kept as int32 beside the positions' bits (the store's `instance` is int32 too)


def _records(slots: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """[n,4] int32 rows: the float32 bits of a position (3) and its slot: one row copy moves both."""
    rec = np.empty((slots.size, 4), np.int32)
    rec.view(np.float32)[:, :3] = positions
    rec[:, 3] = slots
    return rec


def _rows(rec: np.ndarray) -> np.ndarray:
    """[n] 16-byte items viewing C-contiguous [n,4] int32 records: numpy gathers, scatters and masks rows of a 1-D
    array several times faster than rows of a 2-D one (the same bytes are copied)."""
    return np.ascontiguousarray(rec).view("V16").reshape(-1)


def split_records(rec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(slots int64 [n], positions float32 [n,3] C-contiguous) of records."""
    return rec[:, 3].astype(np.int64), np.ascontiguousarray(rec.view(np.float32)[:, :3])


class _BucketView:
    """One voxel's slab of the pool, as the old per-bucket object read it (tests, soak bench): `rec` [capacity,4],
    `n` live rows. A view: valid until the index next inserts."""

    __slots__ = ("_index", "_id")

    def __init__(self, index: VoxelIndex, bucket_id: int) -> None:
        self._index, self._id = index, bucket_id

    @property
    def n(self) -> int:
        """Live records in the bucket."""
        return int(self._index._n[self._id])

    @property
    def rec(self) -> np.ndarray:
        """The bucket's slab of the pool ([capacity,4] int32 view)."""
        ix, i = self._index, self._id
        return ix._pool[ix._start[i] : ix._start[i] + ix._cap[i]]

    @property
    def slots(self) -> np.ndarray:
        """The slot column (int32 view, capacity rows)."""
        return self.rec[:, 3]

    @property
    def positions(self) -> np.ndarray:
        """The position columns (float32 view [capacity,3])."""
        return self.rec.view(np.float32)[:, :3]

    def view(self) -> np.ndarray:
        """The live slots (int64 copy)."""
        return self.rec[: self.n, 3].astype(np.int64)

    def keep(self, mask: np.ndarray) -> None:
        """Keep the live records where `mask` is True (in order)."""
        rec = self.rec
        kept = rec[: self.n][mask]
        rec[: kept.shape[0]] = kept
        self._index._n[self._id] = kept.shape[0]


# the buckets of a gather: their codes (list), their ids (int64 array), and all their records, in that order
Gathered = tuple[list[int], np.ndarray, np.ndarray]
NO_RECORDS: Gathered = ([], np.zeros(0, np.int64), np.zeros((0, 4), np.int32))


def _spans(starts: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """Concatenated ranges [starts[i], starts[i] + sizes[i]) as one index array (CSR-style gather / scatter)."""
    total = int(sizes.sum())
    return np.repeat(starts - (np.cumsum(sizes) - sizes), sizes) + np.arange(total)


@lru_cache(maxsize=8)
def _frustum_in_camera(fx: float, fy: float, cx: float, cy: float, width: int, height: int, far_m: float,
                       margin_px: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The culling frustum in the camera frame: its apex and far corners [5,3], the inward normals of its planes
    [6,3] (near z > 0, far z < far, the four sides) and their offsets [6]. Fixed for a camera and depth range, so
    made once, not per frame."""
    m, wr, hb = margin_px, width - 1 + margin_px, height - 1 + margin_px
    corners_px = np.array([[-m, -m], [wr, -m], [-m, hb], [wr, hb]])
    xn = (corners_px[:, 0] - cx) / fx
    yn = (corners_px[:, 1] - cy) / fy
    far_cam = np.stack([xn * far_m, yn * far_m, np.full(4, far_m)], axis=1)
    pts_cam = np.vstack([np.zeros((1, 3)), far_cam])
    x0, x1 = xn[0], xn[1]
    y0, y1 = yn[0], yn[2]
    normals = np.array([[0, 0, 1], [0, 0, -1], [1, 0, -x0], [-1, 0, x1], [0, 1, -y0], [0, -1, y1]], dtype=np.float64)
    offsets = np.array([0.0, far_m, 0, 0, 0, 0])
    for a in (pts_cam, normals, offsets):
        a.setflags(write=False)
    return pts_cam, normals, offsets


class VoxelIndex:
    """Voxel hash over the store's slots: `code -> bucket id` (a dict, whose order is the saved order), and every
    bucket a slab of one record pool (`_start`, `_cap`, `_n` per id), so a frame's buckets are gathered, filtered and
    appended to with a few array operations over all of them at once, not one numpy call per bucket."""

    def __init__(self, voxel_m: float = 1.0) -> None:
        self.voxel_m = float(voxel_m)
        self._ids: dict[int, int] = {}
        self._pool = np.zeros((1024, 4), np.int32)
        self._top = 0  # pool rows [0, _top) belong (or belonged) to slabs
        self._start = np.zeros(64, np.int64)
        self._cap = np.zeros(64, np.int64)
        self._n = np.zeros(64, np.int64)
        self._free_ids: list[int] = []
        self._free_slabs: dict[int, list[int]] = {}  # rows -> starts of dead slabs of that size (reused first)
        self._next_id = 0  # ids [0, _next_id) have been handed out

    @property
    def buckets(self) -> dict[int, _BucketView]:
        """code -> view of its bucket, in the index's order (for reading; the update paths do not use it)."""
        return {c: _BucketView(self, i) for c, i in self._ids.items()}

    def codes_of(self, positions: np.ndarray) -> np.ndarray:
        return voxel_codes(np.floor(positions / self.voxel_m))

    def _new_ids(self, k: int) -> list[int]:
        """k bucket ids: freed ones first, then fresh ones (the per-id arrays grow as needed)."""
        free = self._free_ids
        out = [free.pop() for _ in range(min(k, len(free)))]
        if len(out) < k:
            first, need = self._n.size, k - len(out)
            if self._next_id + need > first:
                grow = max(first, need)
                self._start, self._cap, self._n = (np.concatenate([a, np.zeros(grow, np.int64)])
                                                   for a in (self._start, self._cap, self._n))
            out += range(self._next_id, self._next_id + need)
            self._next_id += need
        return out

    def _reserve(self, rows: int) -> None:
        """Room for `rows` more pool rows at `_top`: compacts the live slabs (dropping the dead ones), grows if still
        short."""
        if self._top + rows <= self._pool.shape[0]:
            return
        ids = np.fromiter(self._ids.values(), np.int64, len(self._ids))
        caps = self._cap[ids]
        size = max(2 * (int(caps.sum()) + rows), 1024)
        pool = np.zeros((size, 4), np.int32)
        new_start = np.cumsum(caps) - caps
        ns = self._n[ids]
        _rows(pool)[_spans(new_start, ns)] = _rows(self._pool).take(_spans(self._start[ids], ns))
        self._pool, self._top = pool, int(caps.sum())
        self._free_slabs = {}
        self._start[ids] = new_start

    def insert(self, slots: np.ndarray, codes: np.ndarray, positions: np.ndarray, order: np.ndarray | None = None
               ) -> None:
        """Add slots (with their positions [n,3], the store's) under their voxel codes. `order`: the stable argsort
        of `codes`, where the caller has it already."""
        if slots.size == 0:
            return
        if int(slots.max()) > _MAX_SLOT:
            raise ValueError(f"slot {int(slots.max())} does not fit the index's int32 records")
        if order is None:
            order = np.argsort(codes, kind="stable")
        sc = codes[order]
        rec = _records(slots[order], np.take(np.asarray(positions, np.float32), order, axis=0))
        new_run = np.empty(sc.size, bool)  # where a bucket's run starts (np.r_ costs more than the rest here)
        new_run[0] = True
        np.not_equal(sc[1:], sc[:-1], out=new_run[1:])
        first = np.flatnonzero(new_run)
        counts = np.diff(first, append=sc.size)
        ucodes = sc[first].tolist()
        table = self._ids
        got = [table.get(c, -1) for c in ucodes]
        missing = [j for j, i in enumerate(got) if i < 0]
        if missing:
            for j, i in zip(missing, self._new_ids(len(missing)), strict=True):
                got[j] = table[ucodes[j]] = i
                self._cap[i] = self._n[i] = 0
        ids = np.asarray(got, np.int64)
        n = self._n[ids]
        need = n + counts
        cap = self._cap[ids]
        over = np.flatnonzero(need > cap)
        if over.size:  # new slabs (power-of-two rows) for the buckets that outgrow theirs: a freed one, else at the top
            grown = [1 << (max(int(x), 16) - 1).bit_length() for x in np.maximum(need[over], 2 * cap[over]).tolist()]
            self._reserve(sum(grown))  # first: a compaction drops the free slabs
            oid = ids[over]
            old_start, old_cap = self._start[oid].tolist(), cap[over].tolist()
            new_start = []
            for g in grown:
                free = self._free_slabs.get(g)
                if free:
                    new_start.append(free.pop())
                else:
                    new_start.append(self._top)
                    self._top += g
            rows = _rows(self._pool)
            rows[_spans(np.asarray(new_start, np.int64), n[over])] = rows.take(_spans(self._start[oid], n[over]))
            self._start[oid], self._cap[oid] = new_start, grown
            for a, c in zip(old_start, old_cap, strict=True):
                if c:
                    self._free_slabs.setdefault(c, []).append(a)
        _rows(self._pool)[_spans(self._start[ids] + n, counts)] = _rows(rec)
        self._n[ids] = need

    def remove_dead(self, codes: np.ndarray, alive: np.ndarray) -> None:
        """Filter the buckets `codes` down to the slots still alive (call right after releasing slots), in one
        gather and one mask."""
        gathered = self.gather_records(np.unique(codes))
        if gathered[0]:
            self.keep_gathered(gathered, alive[gathered[2][:, 3]])

    def keep_gathered(self, gathered: Gathered, keep: np.ndarray) -> None:
        """Keep only the records where `keep` is True in the buckets of `gathered` (from `gather_records`, no
        insertion since); a bucket left empty is deleted, one that keeps everything is not rewritten."""
        codes, ids, rec = gathered
        if not codes:
            return
        sizes = self._n[ids]
        ends = np.cumsum(sizes)
        kept_before = np.concatenate([[0], np.cumsum(keep)])
        lo = kept_before[ends - sizes]
        k = kept_before[ends] - lo
        changed = k != sizes
        empty = k == 0
        if not changed.any() and not empty.any():
            return
        write = changed & ~empty
        dst = _spans(self._start[ids[write]], k[write])
        _rows(self._pool)[dst] = _rows(rec)[keep & np.repeat(write, sizes)]
        self._n[ids] = k
        for j in np.flatnonzero(empty).tolist():
            del self._ids[codes[j]]
            i = int(ids[j])
            self._free_ids.append(i)
            self._free_slabs.setdefault(int(self._cap[i]), []).append(int(self._start[i]))

    def frustum_voxels(
        self, T_mem_cam: np.ndarray, K: np.ndarray, width: int, height: int, far_m: float, margin_px: float = 0.5
    ) -> np.ndarray:
        """Codes of the non-empty voxels whose box meets the frustum {0 < z <= far, inside the image}.

        Exact box-against-plane test (a voxel is dropped when it lies wholly outside one of the six planes), on the
        voxels of the frustum's bounding box, or on the stored voxels when there are fewer of those. The image spans
        pixel `-margin_px` to `width - 1 + margin_px`: 0.5 for nearest-pixel culling, 1.5 for the reference's
        truncation toward zero after its +0.5 px principal-point shift (cull.GATHER_MARGIN_PX).
        """
        pts_cam, normals, offsets = _frustum_in_camera(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]),
                                                       width, height, float(far_m), float(margin_px))
        R, t = T_mem_cam[:3, :3], T_mem_cam[:3, 3]
        pts = pts_cam @ R.T + t
        v = self.voxel_m
        lo = np.floor(pts.min(axis=0) / v).astype(np.int64)
        hi = np.floor(pts.max(axis=0) / v).astype(np.int64)
        n_box = int(np.prod(hi - lo + 1))
        if n_box <= len(self._ids):  # the box's voxels, first axis slowest (= meshgrid "ij", stacked), by broadcasts
            ax0, ax1, ax2 = (np.arange(lo[i], hi[i] + 1) for i in range(3))
            ijk = np.empty((ax0.size, ax1.size, ax2.size, 3), np.int64)
            ijk[..., 0], ijk[..., 1], ijk[..., 2] = ax0[:, None, None], ax1[None, :, None], ax2
            ijk = ijk.reshape(-1, 3)
        else:
            ijk = decode_voxel_codes(np.fromiter(self._ids.keys(), np.int64, len(self._ids)))
            ijk = ijk[np.all((ijk >= lo) & (ijk <= hi), axis=1)]
        centres_cam = ((ijk + 0.5) * v - t) @ R  # world -> camera
        # half-extent of the (rotated) voxel box along each plane normal: v/2 * sum_i |n . R^T e_i|
        reach = 0.5 * v * np.abs(normals @ R.T).sum(axis=1)
        inside = (centres_cam @ normals.T + offsets) >= -reach  # [n, 6]: within reach of each plane
        keep = inside[:, 0] & inside[:, 1]  # = inside.all(axis=1), column by column (a reduction over 6 is slow)
        for j in range(2, 6):
            keep &= inside[:, j]
        return voxel_codes(ijk)[keep]  # = voxel_codes(ijk[keep]): a 1-D mask is faster than one over [n,3] rows

    def gather(self, codes: np.ndarray) -> np.ndarray:
        """All slots of the given voxels."""
        return self.gather_with_positions(codes)[0]

    def gather_records(self, codes: np.ndarray) -> Gathered:
        """The buckets of the given (distinct) voxels that exist, and all their records (for `keep_gathered`)."""
        ids = np.fromiter(map(self._ids.get, codes.tolist(), repeat(-1)), np.int64, len(codes))  # -1: no bucket
        hit = ids >= 0
        if not hit.any():
            return NO_RECORDS
        ids = ids[hit]
        rec = np.take(self._pool, _spans(self._start[ids], self._n[ids]), axis=0)
        return np.asarray(codes)[hit].tolist(), ids, rec

    def gather_with_positions(self, codes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """All slots of the given voxels and their positions [n,3] float32, read from the buckets' own copies."""
        return split_records(self.gather_records(codes)[2])

    def n_entries(self) -> int:
        return int(self._n[self._live_ids()].sum())

    def nbytes(self) -> int:
        """Bytes held: the record pool (live slabs, their headroom and dead slabs until the next compaction)."""
        return int(self._pool.nbytes + 3 * self._n.nbytes)

    def _live_ids(self) -> np.ndarray:
        """The ids of the existing buckets, in the index's order."""
        return np.fromiter(self._ids.values(), np.int64, len(self._ids))

    # persistence: the bucket content order matters only for speed, but keep it for bit-exact replays
    def state(self) -> dict[str, np.ndarray]:
        codes = np.array(list(self._ids.keys()), dtype=np.int64)
        ids = self._live_ids()
        sizes = self._n[ids].copy()
        flat = self._pool[_spans(self._start[ids], sizes), 3].astype(np.int64)
        return {"index.codes": codes, "index.sizes": sizes, "index.slots": flat,
                "index.voxel_m": np.array([self.voxel_m])}

    @classmethod
    def from_state(cls, st: dict[str, np.ndarray], positions: np.ndarray) -> VoxelIndex:
        """Rebuild from `state()` arrays; `positions` is the store's position buffer (bucket copies are not saved)."""
        self = cls(float(st["index.voxel_m"][0]))
        sizes = st["index.sizes"].astype(np.int64)
        flat = st["index.slots"].astype(np.int64)
        ids = self._new_ids(sizes.size)
        for code, i in zip(st["index.codes"].tolist(), ids, strict=True):
            self._ids[int(code)] = i
        caps = np.maximum(sizes, 16)
        self._reserve(int(caps.sum()))
        at = np.asarray(ids, np.int64)
        self._start[at], self._cap[at], self._n[at] = np.cumsum(caps) - caps, caps, sizes
        self._top = int(caps.sum())
        self._pool[_spans(self._start[at], sizes)] = _records(flat, positions[flat])
        return self
