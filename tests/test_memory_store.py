"""`PatchStore.insert` writes every point to the slot it returns, whether the free slots form one run or not."""

from __future__ import annotations

import numpy as np

from runtime.memory.store import PatchStore


def _insert(store: PatchStore, n: int, seq: int, rng: np.random.Generator) -> tuple[np.ndarray, tuple]:
    data = (rng.normal(size=(n, 3)).astype(np.float32), rng.uniform(0, 6, n).astype(np.float32),
            rng.uniform(0, 1, n).astype(np.float32), rng.normal(size=(n, store.feature_dim)).astype(np.float16))
    return store.insert(*data, seq=seq), data


def _check(store: PatchStore, slots: np.ndarray, data: tuple, seq: int) -> None:
    positions, theta, scale, features = data
    np.testing.assert_array_equal(store.positions[slots], positions)
    np.testing.assert_array_equal(store.theta[slots], theta)
    np.testing.assert_array_equal(store.scale[slots], scale)
    np.testing.assert_array_equal(store.features[slots], features)
    assert (store.seq[slots] == seq).all() and store.alive[slots].all() and (store.instance[slots] == -1).all()


def test_insert_into_one_run_and_into_interleaved_free_slots() -> None:
    rng = np.random.default_rng(0)
    store = PatchStore(8, capacity=16)
    first, data = _insert(store, 10, 0, rng)
    assert (np.diff(first) == 1).all(), "a fresh store hands out one ascending run"
    _check(store, first, data, 0)
    store.release(np.array([4, 6]))
    store.release(np.array([3, 5]))  # the free stack's top is now 3, 5, 4, 6: a run of slots, but not in order
    again, data2 = _insert(store, 4, 1, rng)
    assert sorted(again.tolist()) == [3, 4, 5, 6] and again.tolist() != [3, 4, 5, 6]
    _check(store, again, data2, 1)
    keep = np.setdiff1d(first, again)
    _check(store, keep, tuple(a[np.searchsorted(first, keep)] for a in data), 0)
    more, data3 = _insert(store, 12, 2, rng)  # grows the buffers
    _check(store, more, data3, 2)
    assert store.n_alive == 10 + 12


def test_age_fifo_drops_dead_slots_and_oldest_answers_the_same():
    from runtime.memory.store import PatchStore

    rng = np.random.default_rng(3)
    a, b = PatchStore(4, 16), PatchStore(4, 16)
    for seq in range(400):
        for s in (a, b):
            n = 300
            s.insert(np.zeros((n, 3), np.float32), np.zeros(n, np.float32), np.zeros(n, np.float32),
                     np.zeros((n, 4), np.float16), seq=seq)
        dead = rng.choice(np.flatnonzero(a.alive[: a.high_water]), 290, replace=False)
        a.release(dead)
        b.release(dead)
        b._compact_batches()  # b compacts every step, a only when its FIFO outgrows the live points
    assert a._batch_entries <= 2 * a.n_alive + 65536
    assert sum(x.size for _, x in b.batches) == b.n_alive
    np.testing.assert_array_equal(a.oldest(1500), b.oldest(1500))


def test_the_row_past_the_slots_stays_zero_through_growth_reuse_and_reload() -> None:
    """The padded encoder batches read their pads from `features_and_zero_row`'s extra row: it must stay zero
    whatever is written to the slots, and the rows before it must be the store's features."""
    rng = np.random.default_rng(1)
    store = PatchStore(8, capacity=16)
    for seq in range(6):  # fills the store to its last slot, grows it twice, reuses freed slots
        slots, _ = _insert(store, int(rng.integers(5, 20)), seq, rng)
        store.features[slots] = np.float16(7.0)  # every written slot non-zero, up to the last one
        store.release(slots[::3])
        rows, zero = store.features_and_zero_row()
        assert zero == store.capacity and rows.shape == (store.capacity + 1, 8)
        assert not rows[zero].any()
        np.testing.assert_array_equal(rows[:zero], store.features)
    loaded = PatchStore.from_state(8, store.state())
    rows, zero = loaded.features_and_zero_row()
    assert not rows[zero].any()
    np.testing.assert_array_equal(rows[:zero], loaded.features)


def test_features_assigned_from_outside_are_what_the_zero_row_buffer_holds() -> None:
    rng = np.random.default_rng(2)
    store = PatchStore(8, capacity=16)
    slots, data = _insert(store, 10, 0, rng)
    store.features = store.features.copy()  # no longer a view of the buffer with the zero row
    store.features[slots[0]] = np.float16(3.0)
    rows, zero = store.features_and_zero_row()
    np.testing.assert_array_equal(rows[:zero], store.features)
    assert (rows[slots[0]] == 3.0).all() and not rows[zero].any()
    store.features[slots[1]] = np.float16(5.0)  # paired again: later writes land in the same buffer
    assert (store.features_and_zero_row()[0][slots[1]] == 5.0).all()
