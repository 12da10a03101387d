"""`VoxelIndex`: a hash of coarse voxel cells -> slots, so culling touches only points that can lie in the view.

A point lives in the bucket of `floor(p / voxel_m)`. For a frame, the voxels whose bounding sphere meets the culling
frustum (side planes, near 0, far Delta) are enumerated inside the frustum's bounding box and only their points are
projected: the cost grows with the points near the view, not with the size of the map. Buckets are kept exact
(removal filters the touched buckets right away), so a slot appears at most once.
"""

from __future__ import annotations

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


def split_records(rec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(slots int64 [n], positions float32 [n,3] C-contiguous) of records."""
    return rec[:, 3].astype(np.int64), np.ascontiguousarray(rec.view(np.float32)[:, :3])


class _Bucket:
    """The slots of one voxel and a copy of their positions (contiguous, so culling reads no scattered rows), as
    int32 records (`_records`): one concatenation gathers both, one slice assignment writes both back."""

    __slots__ = ("rec", "n")

    def __init__(self) -> None:
        self.rec = np.zeros((16, 4), dtype=np.int32)
        self.n = 0

    @property
    def slots(self) -> np.ndarray:
        """The slot column (int32 view, capacity rows)."""
        return self.rec[:, 3]

    @property
    def positions(self) -> np.ndarray:
        """The position columns (float32 view [capacity,3])."""
        return self.rec.view(np.float32)[:, :3]

    def extend(self, new: np.ndarray, positions: np.ndarray) -> None:
        self.extend_records(_records(np.asarray(new), np.asarray(positions, np.float32)))

    def extend_records(self, rec: np.ndarray) -> None:
        need = self.n + rec.shape[0]
        if need > self.rec.shape[0]:
            grown = np.zeros((max(need, 2 * self.rec.shape[0]), 4), dtype=np.int32)
            grown[: self.n] = self.rec[: self.n]
            self.rec = grown
        self.rec[self.n : need] = rec
        self.n = need

    def view(self) -> np.ndarray:
        """The live slots (int64 copy)."""
        return self.rec[: self.n, 3].astype(np.int64)

    def keep(self, mask: np.ndarray) -> None:
        kept = self.rec[: self.n][mask]
        self.rec[: kept.shape[0]] = kept
        self.n = kept.shape[0]


Gathered = tuple[list[tuple[int, _Bucket]], np.ndarray]  # (code, bucket) pairs and their records, in that order


class VoxelIndex:
    """Voxel hash over the store's slots."""

    def __init__(self, voxel_m: float = 1.0) -> None:
        self.voxel_m = float(voxel_m)
        self.buckets: dict[int, _Bucket] = {}

    def codes_of(self, positions: np.ndarray) -> np.ndarray:
        return voxel_codes(np.floor(positions / self.voxel_m))

    def insert(self, slots: np.ndarray, codes: np.ndarray, positions: np.ndarray) -> None:
        """Add slots (with their positions [n,3], the store's) under their voxel codes."""
        if slots.size == 0:
            return
        if int(slots.max()) > _MAX_SLOT:
            raise ValueError(f"slot {int(slots.max())} does not fit the index's int32 records")
        order = np.argsort(codes, kind="stable")
        sc = codes[order]
        rec = _records(slots[order], np.asarray(positions, np.float32)[order])
        cuts = np.flatnonzero(np.diff(sc)) + 1
        starts = np.concatenate([[0], cuts]).tolist()
        ends = np.concatenate([cuts, [sc.size]]).tolist()
        buckets = self.buckets
        for code, a, b in zip(sc[starts].tolist(), starts, ends, strict=True):
            bucket = buckets.get(code)
            if bucket is None:
                bucket = buckets[code] = _Bucket()
            n = bucket.n
            if n + b - a > bucket.rec.shape[0]:
                bucket.extend_records(rec[a:b])
            else:  # `extend_records` inlined: one slice write per bucket (a frame touches ~100)
                bucket.rec[n : n + b - a] = rec[a:b]
                bucket.n = n + b - a

    def remove_dead(self, codes: np.ndarray, alive: np.ndarray) -> None:
        """Filter the buckets `codes` down to the slots still alive (call right after releasing slots).

        Every touched bucket is read in one gather and filtered in one mask; only the write-back is per bucket."""
        buckets = self.buckets
        found = [(c, b) for c in np.unique(codes).tolist() if (b := buckets.get(c)) is not None]
        for c in [c for c, b in found if b.n == 0]:
            del buckets[c]
        found = [(c, b) for c, b in found if b.n]
        if not found:
            return
        rec = np.concatenate([b.rec[: b.n] for _, b in found])
        self.keep_gathered((found, rec), alive[rec[:, 3]])

    def keep_gathered(self, gathered: Gathered, keep: np.ndarray) -> None:
        """Keep only the records where `keep` is True in the buckets of `gathered` (from `gather_records`, no
        insertion since); a bucket left empty is deleted, one that keeps everything is not rewritten."""
        found, rec = gathered
        if not found:
            return
        sizes = np.fromiter((b.n for _, b in found), np.int64, len(found))
        ends = np.cumsum(sizes)
        kept_before = np.concatenate([[0], np.cumsum(keep)])
        lo, hi = kept_before[ends - sizes].tolist(), kept_before[ends].tolist()
        kept_rec = rec[keep]
        buckets = self.buckets
        for (code, b), n, a, z in zip(found, sizes.tolist(), lo, hi, strict=True):
            k = z - a
            if k == n:
                continue
            if k == 0:
                del buckets[code]
                continue
            b.rec[:k] = kept_rec[a:z]
            b.n = k

    def frustum_voxels(
        self, T_mem_cam: np.ndarray, K: np.ndarray, width: int, height: int, far_m: float, margin_px: float = 0.5
    ) -> np.ndarray:
        """Codes of the non-empty voxels whose box meets the frustum {0 < z <= far, inside the image}.

        Exact box-against-plane test (a voxel is dropped when it lies wholly outside one of the six planes), on the
        voxels of the frustum's bounding box, or on the stored voxels when there are fewer of those. The image spans
        pixel `-margin_px` to `width - 1 + margin_px`: 0.5 for nearest-pixel culling, 1.5 for the reference's
        truncation toward zero after its +0.5 px principal-point shift (cull.GATHER_MARGIN_PX).
        """
        m, wr, hb = margin_px, width - 1 + margin_px, height - 1 + margin_px
        corners_px = np.array([[-m, -m], [wr, -m], [-m, hb], [wr, hb]])
        xn = (corners_px[:, 0] - K[0, 2]) / K[0, 0]
        yn = (corners_px[:, 1] - K[1, 2]) / K[1, 1]
        far_cam = np.stack([xn * far_m, yn * far_m, np.full(4, far_m)], axis=1)
        pts_cam = np.vstack([np.zeros((1, 3)), far_cam])
        R, t = T_mem_cam[:3, :3], T_mem_cam[:3, 3]
        pts = pts_cam @ R.T + t
        v = self.voxel_m
        lo = np.floor(pts.min(axis=0) / v).astype(np.int64)
        hi = np.floor(pts.max(axis=0) / v).astype(np.int64)
        n_box = int(np.prod(hi - lo + 1))
        if n_box <= len(self.buckets):
            axes = [np.arange(lo[i], hi[i] + 1) for i in range(3)]
            ijk = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        else:
            ijk = decode_voxel_codes(np.fromiter(self.buckets.keys(), np.int64, len(self.buckets)))
            ijk = ijk[np.all((ijk >= lo) & (ijk <= hi), axis=1)]
        centres_cam = ((ijk + 0.5) * v - t) @ R  # world -> camera
        # inward plane normals in the camera frame: near (z > 0), far (z < far), and the four side planes
        x0, x1 = xn[0], xn[1]
        y0, y1 = yn[0], yn[2]
        normals = np.array(
            [[0, 0, 1], [0, 0, -1], [1, 0, -x0], [-1, 0, x1], [0, 1, -y0], [0, -1, y1]], dtype=np.float64
        )
        offsets = np.array([0.0, far_m, 0, 0, 0, 0])
        # half-extent of the (rotated) voxel box along each plane normal: v/2 * sum_i |n . R^T e_i|
        reach = 0.5 * v * np.abs(normals @ R.T).sum(axis=1)
        dist = centres_cam @ normals.T + offsets
        keep = np.all(dist >= -reach, axis=1)
        return voxel_codes(ijk[keep])

    def gather(self, codes: np.ndarray) -> np.ndarray:
        """All slots of the given voxels."""
        return self.gather_with_positions(codes)[0]

    def gather_records(self, codes: np.ndarray) -> Gathered:
        """The buckets of the given (distinct) voxels that exist, and all their records (for `keep_gathered`)."""
        buckets = self.buckets
        found = [(c, b) for c in codes.tolist() if (b := buckets.get(c)) is not None]
        if not found:
            return found, np.zeros((0, 4), np.int32)
        return found, np.concatenate([b.rec[: b.n] for _, b in found])

    def gather_with_positions(self, codes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """All slots of the given voxels and their positions [n,3] float32, read from the buckets' own copies."""
        return split_records(self.gather_records(codes)[1])

    def n_entries(self) -> int:
        return sum(b.n for b in self.buckets.values())

    def nbytes(self) -> int:
        return sum(b.rec.nbytes for b in self.buckets.values())

    # persistence: the bucket content order matters only for speed, but keep it for bit-exact replays
    def state(self) -> dict[str, np.ndarray]:
        codes = np.array(list(self.buckets.keys()), dtype=np.int64)
        sizes = np.array([b.n for b in self.buckets.values()], dtype=np.int64)
        flat = np.concatenate([b.view() for b in self.buckets.values()]) if self.buckets else np.zeros(0, np.int64)
        return {"index.codes": codes, "index.sizes": sizes, "index.slots": flat,
                "index.voxel_m": np.array([self.voxel_m])}

    @classmethod
    def from_state(cls, st: dict[str, np.ndarray], positions: np.ndarray) -> VoxelIndex:
        """Rebuild from `state()` arrays; `positions` is the store's position buffer (bucket copies are not saved)."""
        self = cls(float(st["index.voxel_m"][0]))
        offs = np.cumsum(np.concatenate([[0], st["index.sizes"]])).astype(np.int64)
        flat = st["index.slots"].astype(np.int64)
        for i, code in enumerate(st["index.codes"].tolist()):
            b = _Bucket()
            part = flat[offs[i] : offs[i + 1]]
            b.extend(part, positions[part])
            self.buckets[int(code)] = b
        return self
