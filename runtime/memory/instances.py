"""Instance layer rules (reference §4.2-§4.4): encode point sets, propose the K nearest instances, decide merges."""

from __future__ import annotations

from contextlib import nullcontext

import numpy as np

from runtime.half import serial_casts, to_float32, to_float32_into
from runtime.memory.layers import RowTable
from runtime.memory.networks import MemoryNetworks, instance_feature_dtype
from runtime.memory.proposals import ProposalIndex
from runtime.memory.scratch import EncodeScratch
from runtime.memory.store import PatchStore
from runtime.norms import row_norms


def _subsample(slots: np.ndarray, cap: int | None) -> np.ndarray:
    if cap is None or slots.size <= cap:
        return slots
    return slots[np.linspace(0, slots.size - 1, cap).round().astype(np.int64)]


def centre_of(store: PatchStore, slots: np.ndarray) -> np.ndarray:
    """Mean position of a point set (float64 accumulation, float32 result)."""
    return store.positions[slots].astype(np.float64).mean(axis=0).astype(np.float32)


def centres_of(store: PatchStore, sets: list[np.ndarray]) -> np.ndarray:
    """[len(sets),3] `centre_of` of each set in one pass (the same floats: a float64 sum per set, then the mean)."""
    sizes = np.fromiter((s.size for s in sets), dtype=np.int64, count=len(sets))
    if sizes.size == 0 or not sizes.all():
        return np.stack([centre_of(store, s) for s in sets]) if sets else np.zeros((0, 3), np.float32)
    p = np.take(store.positions, np.concatenate(sets), axis=0).astype(np.float64)  # take: small rows, faster
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    return (np.add.reduceat(p, starts, axis=0) / sizes[:, None]).astype(np.float32)


# Sets whose sizes differ by more than SIZE_CLASS_RATIO go into separate encoder calls: the transformer's cost grows
# with batch x padded length^2, so padding small instances to the points of the largest costs several times what
# separate size classes cost (tiny build, static fixture). Below SMALL_SET_POINTS padding is cheaper than another call.
# A padded key is masked, so the embeddings are the same bits either way (tests/test_memory_instances.py).
SIZE_CLASS_RATIO = 2.0
SMALL_SET_POINTS = 64
# The encoder's attention scratch is batch x heads x (padded length + 1)^2 floats, and onnxruntime keeps the largest
# call's scratch (arena) or faults it in afresh on every call (no arena): a size class is split so that no call holds
# more point pairs than this (one set at the Scout's max_points_per_encoding of 2048); a larger single set is one call.
MAX_PAIRS_PER_CALL = 2049 * 2049


def size_classes(sizes: np.ndarray, ratio: float = SIZE_CLASS_RATIO,
                 small: int = SMALL_SET_POINTS) -> list[np.ndarray]:
    """Indices of `sizes` grouped into encoder batches, largest first: a batch holds sizes within `ratio` of its
    largest (or all sets when its largest has at most `small` points). One search per batch, not a step per set."""
    sizes = np.asarray(sizes)
    order = np.argsort(-sizes, kind="stable")
    desc = sizes[order]
    neg_reach = -(desc * ratio)  # ascending: a set joins a batch of largest `top` while its size * ratio >= top
    batches: list[np.ndarray] = []
    lo, n = 0, desc.size
    while lo < n:
        top = desc[lo]
        hi = n if top <= small else max(lo + 1, int(np.searchsorted(neg_reach, -top, side="right")))
        batches.append(order[lo:hi])
        lo = hi
    return batches


def bounded_calls(sizes: np.ndarray, idx: np.ndarray, max_pairs: int = MAX_PAIRS_PER_CALL) -> list[np.ndarray]:
    """`idx` (one size class, largest first) cut into consecutive calls of at most `max_pairs` padded point pairs
    (batch x (longest + 1)^2); a single set above the bound is a call of its own. Embeddings are the same bits."""
    if idx.size == 0:
        return [idx]
    out: list[np.ndarray] = []
    start, n = 0, idx.size
    while start < n:
        top = int(sizes[idx[start]])
        stop = start + max(1, max_pairs // (top + 1) ** 2)  # the longest is the call's first set
        out.append(idx[start:stop])
        start = stop
    return out


PER_SET_ROWS = 64  # from this longest set on, a batch is gathered and cast set by set (fewer rows than the padded)


def _gather_float32(store: PatchStore, rows: np.ndarray, scratch: EncodeScratch | None) -> np.ndarray:
    """`to_float32(store.features[rows])`, into `scratch`'s buffers when given (and the batch fits them)."""
    buf = None if scratch is None else scratch.rows(rows.size, store.feature_dim)
    if buf is None:
        return to_float32(store.features[rows])
    half, out = buf
    np.take(store.features, rows, axis=0, out=half, mode="clip")  # "clip": unbuffered; every row is in range
    return to_float32_into(half, out)


def _gather_half(store: PatchStore, rows: np.ndarray, scratch: EncodeScratch | None) -> np.ndarray:
    """`store.features[rows]` (float16, as stored), into `scratch`'s float16 buffer when given and it fits."""
    out = None if scratch is None else scratch.half(rows.size, store.feature_dim)
    return store.features.take(rows, axis=0, out=out, mode="clip")  # "clip": unbuffered; every row is in range


def _pad_index(mask: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """[B, N] rows of a padded batch (`mask`, sets of `lengths`) in the sets' concatenation: each real row at its
    point, each pad at its set's first point."""
    n_max = mask.shape[1]
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    return np.where(mask, starts[:, None] + np.arange(n_max)[None, :], starts[:, None])


def _padded_half(store: PatchStore, slots: np.ndarray, mask: np.ndarray, scratch: EncodeScratch | None
                 ) -> np.ndarray:
    """[B, N, D] float16 features of sets whose points are concatenated in `slots`, each padded with zeros to the
    mask's N, gathered from the store into `scratch`'s float16 buffer when given and it fits: one gather of every
    padded row, each pad reading the store's zero row (`PatchStore.features_and_zero_row`)."""
    (b, n_max), d = mask.shape, store.feature_dim
    buf = None if scratch is None else scratch.half(b * n_max, d)
    flat = np.empty((b * n_max, d), np.float16) if buf is None else buf
    source, zero = store.features_and_zero_row()
    at = np.full(b * n_max, zero, np.int64)
    at[mask.reshape(-1)] = slots  # row-major: set by set, each set's points in order
    source.take(at, axis=0, out=flat, mode="clip")  # "clip": unbuffered; every row is in range
    return flat.reshape(b, n_max, d)


def point_codes(store: PatchStore, slots: np.ndarray, centres: np.ndarray, sizes: np.ndarray,
                norm_of_world_position: bool) -> np.ndarray:
    """[len(slots), 7] per-point codes of point sets concatenated in `slots` (set i: `sizes[i]` points, centre
    `centres[i]`). Each column is written in place by its ufunc (fewer numpy calls: each one is slow right after a
    network run)."""
    p = np.take(store.positions, slots, axis=0)  # = positions[slots] (take is faster on small rows)
    codes = np.empty((slots.size, 7), np.float32)
    rel = codes[:, :3]
    for j in range(3):  # = p - repeat(centres): column by column (one pass over [n, 3] into [n, 7] rows is slower)
        np.subtract(p[:, j], np.repeat(centres[:, j], sizes), out=rel[:, j])
    codes[:, 3] = row_norms(p if norm_of_world_position else rel)
    th = store.theta[slots]
    np.sin(th, out=codes[:, 4])
    np.cos(th, out=codes[:, 5])
    codes[:, 6] = store.scale[slots]
    return codes


def _padded_batch(store: PatchStore, sets: list[np.ndarray], centres: np.ndarray, norm_of_world_position: bool,
                  scratch: EncodeScratch | None = None,
                  dtype: type | np.dtype = np.float32) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """features [B,N,D] in `dtype` (float32, or float16 = the stored rows as they are), per-point codes [B,N,7] and
    mask [B,N] of point sets padded to the longest. With `scratch`, the features are a view of its buffers, valid
    until the next batch."""
    slots = np.concatenate(sets) if len(sets) > 1 else sets[0]
    sizes = np.fromiter((s.size for s in sets), np.int64, len(sets))
    codes = point_codes(store, slots, centres, sizes, norm_of_world_position)
    return _batch_of(store, sets, slots, codes, scratch, dtype)


def _batch_of(store: PatchStore, sets: list[np.ndarray], slots: np.ndarray, codes: np.ndarray,
              scratch: EncodeScratch | None, dtype: type | np.dtype) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`_padded_batch` of sets whose points (`slots`, concatenated in set order) have their codes already."""
    half_out = np.dtype(dtype) == np.float16
    b = len(sets)
    if b == 1:  # one set needs no padding: the gathered rows are the batch (often a large re-encoded instance)
        gather = _gather_half if half_out else _gather_float32
        return gather(store, slots, scratch)[None], codes[None], np.ones((1, slots.size), bool)
    lengths = np.fromiter((s.size for s in sets), np.int64, b)
    n_max = int(lengths.max())
    mask = np.arange(n_max)[None, :] < lengths[:, None]
    buf = None if scratch is None or n_max < PER_SET_ROWS or half_out else scratch.rows(b * n_max, store.feature_dim)
    if half_out:
        feats = _padded_half(store, slots, mask, scratch)
    elif buf is None:  # one gather of every padded row in float16 (pads repeat a set's first point), one fast cast
        at = _pad_index(mask, lengths)
        feats = _gather_float32(store, slots[at].reshape(-1), scratch).reshape(b, n_max, store.feature_dim)
        feats[~mask] = 0.0
    else:  # set by set: the pads are not gathered, and each set's float16 rows stay in cache
        half, out = buf
        feats = out.reshape(b, n_max, store.feature_dim)
        source = store.features
        row = half[:n_max]  # one padded row in float16: the set's points, then zeros; cast whole, pads included
        dirty = n_max  # row[dirty:] is known to be zero (nothing yet)
        for i, s in enumerate(sets):  # half and out are C-contiguous [rows, D]: so are these slices
            source.take(s, axis=0, out=row[: s.size], mode="clip")
            if dirty > s.size:
                row[s.size : dirty] = 0  # what a longer set left there (sets come longest first: rarely much)
            dirty = s.size
            to_float32_into(row, feats[i], checked=True)
    pos = np.zeros((b, n_max, 7), np.float32)
    pos.reshape(-1).view("V28")[mask.reshape(-1)] = codes.reshape(-1).view("V28")  # = pos[mask] = codes, as
    # 28-byte items (numpy masks rows of a 1-D array several times faster than short rows of a 2-D one)
    return feats, pos, mask


def encode_point_sets(
    networks: MemoryNetworks,
    store: PatchStore,
    sets: list[np.ndarray],
    centres: np.ndarray,
    norm_of_world_position: bool,
    cap: int | None = None,
    scratch: EncodeScratch | None = None,
) -> np.ndarray:
    """Instance-encoder embeddings [len(sets), D] of point sets, one padded, masked call per size class
    (reference §4.2: the public code encodes each set alone, unpadded; a masked key changes nothing).
    `scratch` holds the batches' feature buffers between calls (fresh arrays without it). The features go in the
    dtype the networks take (`instance_feature_dtype`): float16 ones get the stored rows without a cast.

    Per point e_i = [p_i - c (3), ||p_i|| (or ||p_i - c||), sin theta_i, cos theta_i, s_i].
    """
    if not sets:
        return np.zeros((0, store.feature_dim), np.float32)
    sets = [_subsample(s, cap) for s in sets]
    dtype = instance_feature_dtype(networks)
    sizes = np.fromiter((s.size for s in sets), dtype=np.int64, count=len(sets))
    out = np.empty((len(sets), store.feature_dim), np.float32)
    calls = [call for cls in size_classes(sizes) for call in bounded_calls(sizes, cls)]
    # every call's points and codes in one gather, in call order; each call takes its slice of them
    order = np.concatenate(calls) if len(calls) > 1 else calls[0]
    ordered = [sets[i] for i in order.tolist()]
    slots = np.concatenate(ordered) if len(ordered) > 1 else ordered[0]
    codes = point_codes(store, slots, centres[order], sizes[order], norm_of_world_position)
    casting = np.dtype(dtype) != np.float16
    first, lo = 0, 0
    for idx in calls:
        last, hi = first + idx.size, lo + int(sizes[idx].sum())
        with serial_casts() if casting else nullcontext():  # many small casts: one thread, less CPU (runtime.half)
            batch = _batch_of(store, ordered[first:last], slots[lo:hi], codes[lo:hi], scratch, dtype)
        first, lo = last, hi
        emb = np.asarray(networks.encode_instances(*batch), dtype=np.float32)
        if emb.shape != (idx.size, store.feature_dim):
            raise ValueError(f"instance encoder returned {emb.shape}, expected {(idx.size, store.feature_dim)}")
        out[idx] = emb
    return out


def decide_merges(
    networks: MemoryNetworks,
    instances: RowTable,
    new_features: np.ndarray,
    new_centres: np.ndarray,
    k: int,
    proposals: ProposalIndex | None = None,
    max_distance_m: float | None = None,
) -> np.ndarray:
    """Target instance row per new 2D instance (-1 = create), from the K nearest instances and one batched call.

    Merge into the nearest proposal the discriminator calls "same" (logit1 > logit0); state from before this frame.
    `proposals` keeps the K-NN tree between calls (a fresh one is built when it is None). `max_distance_m`: a
    proposal whose centre is farther from the new instance's is never merged (None: no gate, as the public code).
    """
    g = new_features.shape[0]
    targets = np.full(g, -1, np.int64)
    if g == 0 or len(instances) == 0:
        return targets
    nn = (proposals or ProposalIndex()).query(instances, new_centres, k)
    k_eff = nn.shape[1]
    old = instances.features[nn.reshape(-1)]
    new = np.repeat(new_features, k_eff, axis=0)
    delta = (np.repeat(new_centres, k_eff, axis=0) - instances.positions[nn.reshape(-1)]).astype(np.float32)
    logits = np.asarray(networks.discriminate(old, new, delta), dtype=np.float32)
    if logits.shape != (g * k_eff, 2):
        raise ValueError(f"merge discriminator returned {logits.shape}, expected {(g * k_eff, 2)}")
    same = (logits[:, 1] > logits[:, 0]).reshape(g, k_eff)
    if max_distance_m is not None:
        same &= (np.linalg.norm(delta.astype(np.float64), axis=1) <= max_distance_m).reshape(g, k_eff)
    has = same.any(axis=1)
    first = same.argmax(axis=1)
    targets[has] = nn[np.flatnonzero(has), first[has]]
    return targets
