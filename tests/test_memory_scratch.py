"""The memory's reused pieces give what the fresh ones gave: encoder batches from `EncodeScratch`, the index's
gathered-bucket filter (`keep_gathered`) against `remove_dead`, `MemberLists.many` against row-by-row reads, and the
zone centres of one `reduceat` against each zone's mean."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from runtime.memory.index import VoxelIndex
from runtime.memory.instances import _padded_batch
from runtime.memory.layers import MemberLists
from runtime.memory.scratch import EncodeScratch
from runtime.memory.store import PatchStore


def _store(n: int = 600, d: int = 16, seed: int = 0) -> PatchStore:
    rng = np.random.default_rng(seed)
    store = PatchStore(d, 64)
    store.insert(rng.uniform(-2, 2, (n, 3)).astype(np.float32), rng.uniform(0, 6, n), rng.uniform(0, 1, n),
                 rng.standard_normal((n, d)).astype(np.float16), seq=0)
    return store


def _two_rounds(seed: int, sizes: list[int]) -> Iterator[tuple[PatchStore, EncodeScratch, list, np.ndarray]]:
    """One store and one scratch, and two rounds of random member sets of the given sizes with their centres (the
    second round into the same buffers must not see the first's rows)."""
    store, rng, scratch = _store(), np.random.default_rng(seed), EncodeScratch()
    for _ in range(2):
        sets = [rng.choice(600, s, replace=False) for s in sizes]
        yield store, scratch, sets, np.stack([store.positions[s].mean(axis=0) for s in sets]).astype(np.float32)


@pytest.mark.parametrize("sizes", [[3, 5, 2], [70, 100, 64], [130], [90, 8]])
def test_batches_from_the_scratch_equal_fresh_ones(sizes: list[int]) -> None:
    """Small sets (one padded gather), sets from 64 points (set by set) and a single set, twice in a row into
    the same buffers (the second call must not see the first's rows): the same bits as without a scratch."""
    for store, scratch, sets, centres in _two_rounds(1, sizes):
        fresh = _padded_batch(store, sets, centres, True)
        reused = _padded_batch(store, sets, centres, True, scratch)
        for a, b in zip(fresh, reused, strict=True):
            assert a.dtype == b.dtype and a.shape == b.shape
            np.testing.assert_array_equal(a.view(np.uint8), b.view(np.uint8))
        assert not reused[0][~reused[2]].any(), "pads must be zero"


@pytest.mark.parametrize("sizes", [[3, 5, 2], [70, 100, 64], [130], [90, 8]])
def test_float16_batches_are_the_float32_ones_uncast(sizes: list[int]) -> None:
    """For an encoder that takes float16 features the batch is the stored rows as they are: cast on the host they
    are the float32 batch's bits; codes and mask the same; pads zero; twice into the same float16 buffer."""
    for store, scratch, sets, centres in _two_rounds(2, sizes):
        ref = _padded_batch(store, sets, centres, True)
        for sc in (None, scratch):
            got = _padded_batch(store, sets, centres, True, sc, np.float16)
            assert got[0].dtype == np.float16 and got[0].shape == ref[0].shape
            np.testing.assert_array_equal(got[0].astype(np.float32).view(np.uint32), ref[0].view(np.uint32))
            for a, b in zip(ref[1:], got[1:], strict=True):
                np.testing.assert_array_equal(a, b)
            assert not got[0][~got[2]].any(), "pads must be zero"
    assert scratch._f32.size == 0, "a float16 encoder needs no float32 buffer"


def test_memory_state_is_the_same_whichever_dtype_the_encoder_takes() -> None:
    """The recorded fixture through the Scout's bounds, both profiles: networks that take float16 features leave
    the same state as the same networks taking float32 (their outputs are the same: the features are float16
    values either way)."""
    from runtime.config.robot import load_robot_config
    from runtime.memory import Memory
    from runtime.sources.tum import TumFolder
    from tests.memory_state_hash import DATA, DIM, SensitiveNetworks, state_hash
    from tests.test_memory_support import cell_labels, onehot_features

    class HalfInput(SensitiveNetworks):
        instance_feature_dtype = np.float16

        def encode_instances(self, features, pos_features, mask):
            assert features.dtype == np.float16
            return super().encode_instances(features, pos_features, mask)

    cfg = load_robot_config("scout_mini_d435i").memory.memory_config(DIM)
    frames = list(TumFolder(DATA / "dynamic"))
    for profile in ("paper", "reference"):
        got = []
        for nets in (SensitiveNetworks(DIM), HalfInput(DIM)):
            mem = Memory(nets, profile, cfg)
            for f in frames:
                labels = cell_labels(f)
                mem.update(f, onehot_features(labels, DIM), labels)
            got.append(state_hash(mem))
        assert got[0] == got[1], profile


def test_an_encoder_dtype_other_than_float16_or_float32_is_refused() -> None:
    from runtime.memory.networks import instance_feature_dtype

    class Odd:
        instance_feature_dtype = np.float64

    with pytest.raises(ValueError, match="float16 or float32"):
        instance_feature_dtype(Odd())
    assert instance_feature_dtype(object()) == np.float32


def test_a_batch_above_the_scratch_bound_gets_fresh_arrays() -> None:
    scratch = EncodeScratch(max_bytes=6 * 16 * 10)  # 10 rows of 16 values
    assert scratch.rows(11, 16) is None
    half, full = scratch.rows(10, 16)
    assert half.shape == full.shape == (10, 16) and scratch.nbytes() <= 6 * 16 * 10
    with pytest.raises(ValueError, match="max_bytes must be > 0"):
        EncodeScratch(0)


def _index_pair(seed: int) -> tuple[PatchStore, VoxelIndex, VoxelIndex]:
    store = _store(800, 4, seed)
    slots = np.flatnonzero(store.alive)
    pair = []
    for _ in range(2):
        index = VoxelIndex(0.5)
        index.insert(slots, index.codes_of(store.positions[slots]), store.positions[slots])
        pair.append(index)
    return store, pair[0], pair[1]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_keep_gathered_leaves_the_index_remove_dead_leaves(seed: int) -> None:
    """Drop a random subset (whole voxels emptied included) of the points of some voxels: the filtered buckets,
    their order and the deleted voxels are the same either way, and gathering reads the positions back."""
    store, a, b = _index_pair(seed)
    rng = np.random.default_rng(seed)
    codes = np.array(list(a.buckets.keys()))[rng.random(len(a.buckets)) < 0.5]
    gathered = a.gather_records(codes)
    slots, positions = a.gather_with_positions(codes)
    np.testing.assert_array_equal(positions, store.positions[slots])
    drop = rng.random(slots.size) < 0.4
    drop[: int(a.buckets[int(codes[0])].n)] = True  # the first voxel loses every point
    store.release(slots[drop])
    a.keep_gathered(gathered, ~drop)
    b.remove_dead(b.codes_of(positions[drop]), store.alive)
    assert int(codes[0]) not in a.buckets
    assert a.buckets.keys() == b.buckets.keys() and list(a.buckets) == list(b.buckets)
    for code, bucket in a.buckets.items():
        np.testing.assert_array_equal(bucket.view(), b.buckets[code].view())
        np.testing.assert_array_equal(bucket.positions[: bucket.n], b.buckets[code].positions[: bucket.n])
    sa, sb = a.state(), b.state()
    assert all(np.array_equal(sa[k], sb[k]) and sa[k].dtype == sb[k].dtype for k in sa)


def test_members_many_equals_row_by_row_reads() -> None:
    owner = np.array([0, 1, 0, 2, 1, 1, 0, 2, 2, 0])  # point -> row after some points changed hands

    def keep(r: int, m: np.ndarray) -> np.ndarray:
        return m[owner[m] == r]

    def keep_many(rows: list[int], lists: list[np.ndarray]) -> list[np.ndarray]:
        return [keep(r, m) for r, m in zip(rows, lists, strict=True)]

    def fresh() -> MemberLists:
        lists = MemberLists(4, keep)
        for r, m in enumerate([[0, 1, 2, 6], [1, 4, 5, 3], [3, 7, 8], []]):
            lists[r] = np.asarray(m, np.int64)
        lists.drop(np.array([0, 1, 2]))  # marks rows 0-2 stale
        return lists

    by_row = fresh()
    want = [by_row[r] for r in (2, 0, 3, 1)]
    got = fresh().many([2, 0, 3, 1], keep_many)
    for w, g in zip(want, got, strict=True):
        np.testing.assert_array_equal(w, g)


def test_owned_members_many_equals_owned_members() -> None:
    """The memory's batched filter (one gather of the owners) against its row-by-row one, an empty list included."""
    from types import SimpleNamespace

    from runtime.memory.upkeep import PointUpkeep

    rng = np.random.default_rng(5)
    mem = SimpleNamespace(store=SimpleNamespace(instance=rng.integers(-1, 4, 50).astype(np.int32)))
    rows = [3, 0, 2, 1]
    lists = [rng.choice(50, 12, replace=False), np.zeros(0, np.int64), rng.choice(50, 30, replace=False),
             rng.choice(50, 5, replace=False)]
    got = PointUpkeep._owned_members_many(mem, rows, lists)
    for r, m, g in zip(rows, lists, got, strict=True):
        want = PointUpkeep._owned_members(mem, r, m)
        assert g.dtype == want.dtype
        np.testing.assert_array_equal(g, want)


def test_zone_centres_in_one_pass_equal_each_zone_mean() -> None:
    """`_with_mean_centres` gives every zone the bits of `positions.astype(float64).mean(axis=0)` as float32 (sizes
    1 to 300, so sums of more than the 8 values where numpy's pairwise summation would start are covered)."""
    from runtime.memory.upkeep import _with_mean_centres

    rng = np.random.default_rng(7)
    given = np.float32([1.0, 3.0, 1.0])
    todo = [(i, np.arange(n), (rng.normal(size=(n, 3)) * 10 ** rng.uniform(-3, 3)).astype(np.float32),
             given if i % 5 == 0 else None) for i, n in enumerate(rng.integers(1, 300, 60).tolist())]
    for (cell, _, positions, centre), (cell2, _, _, got) in zip(todo, _with_mean_centres(todo), strict=True):
        assert cell == cell2
        want = given if centre is not None else positions.astype(np.float64).mean(axis=0).astype(np.float32)
        np.testing.assert_array_equal(got.view(np.uint32), want.view(np.uint32))
