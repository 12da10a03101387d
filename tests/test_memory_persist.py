"""Save / load of a whole memory: bit-exact continuation, refusals with clear errors, atomic writes."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from runtime.memory import Memory, MemoryConfig, MemoryFileError
from runtime.memory.persist import read_header
from tests.test_memory_support import (
    OracleNetworks,
    TorchNetworks,
    assert_same_state,
    cell_labels,
    make_frame,
    pose_looking,
    room_boxes,
)

W = 64


def drive(mem: Memory, frames: range, boxes=None) -> None:
    boxes = boxes or room_boxes()
    rng = np.random.default_rng(11)
    feats = rng.standard_normal((40, 576, mem.config.feature_dim)).astype(np.float16)
    for i in frames:
        T = pose_looking(0.3 * math.cos(i), 0.3 * math.sin(i), 1.0, yaw=0.45 * i, pitch_down=0.25)
        frame = make_frame(boxes, T, i)
        mem.update(frame, feats[i], cell_labels(frame))


@pytest.fixture(scope="module")
def nets():
    return TorchNetworks(W)


def test_save_load_and_keep_updating_is_bit_exact(tmp_path: Path, nets):
    # eviction on, so the age FIFO round-trips too; capped encodings keep the transformer calls small
    cfg = MemoryConfig(feature_dim=W, max_points=1500, max_points_per_encoding=64)
    straight = Memory(nets, "reference", cfg)
    drive(straight, range(8))
    first = Memory(nets, "reference", cfg)
    drive(first, range(4))
    path = first.save(tmp_path / "map.d3m")
    resumed = Memory(nets, "reference", cfg)
    resumed.load(path)
    assert_same_state(first, resumed)
    drive(resumed, range(4, 8))
    assert_same_state(straight, resumed)
    assert len(straight.instances) >= 1 and len(straight.zones) >= 1
    assert straight.store.n_alive > 1000 and straight.store.batches[0][0] > 0  # frame 0 was evicted
    ra, rb = straight.readout(), resumed.readout()
    np.testing.assert_array_equal(ra.instance_features, rb.instance_features)
    np.testing.assert_array_equal(ra.zone_positions, rb.zone_positions)


def test_refuses_other_profile_networks_and_version(tmp_path: Path, nets):
    mem = Memory(nets, "paper", MemoryConfig(feature_dim=W))
    drive(mem, range(3))
    path = mem.save(tmp_path / "m.d3m")
    with pytest.raises(MemoryFileError, match="different profile"):
        Memory(nets, "reference", MemoryConfig(feature_dim=W)).load(path)
    with pytest.raises(MemoryFileError, match="different networks"):
        Memory(_Renamed(nets), "paper", MemoryConfig(feature_dim=W)).load(path)
    with pytest.raises(MemoryFileError, match="different config"):
        Memory(nets, "paper", MemoryConfig(feature_dim=W, zone_size_m=3.0)).load(path)
    data = bytearray(path.read_bytes())
    data[8] = 99  # format version field
    other = tmp_path / "v99.d3m"
    other.write_bytes(bytes(data))
    with pytest.raises(MemoryFileError, match="format version 99"):
        Memory(nets, "paper", MemoryConfig(feature_dim=W)).load(other)
    assert read_header(path)["summary"]["frames"] == 3


class _Renamed:
    """The same networks under another weight fingerprint."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.feature_dim = inner.feature_dim

    def fingerprint(self) -> str:
        return "sha256:other-weights"

    def __getattr__(self, name):
        return getattr(self.inner, name)


@pytest.mark.parametrize("damage", ["truncate", "flip", "empty", "garbage"])
def test_damaged_file_refused_and_memory_untouched(tmp_path: Path, damage: str):
    nets = OracleNetworks(16)
    src = Memory(nets, "paper", MemoryConfig(feature_dim=16))
    drive(src, range(4))
    path = src.save(tmp_path / "m.d3m")
    data = bytearray(path.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "flip":
        data[len(data) // 2] ^= 0xFF
    elif damage == "empty":
        data = bytearray()
    else:
        data = bytearray(b"not a memory at all, just text\n" * 10)
    path.write_bytes(bytes(data))
    target = Memory(nets, "paper", MemoryConfig(feature_dim=16))
    drive(target, range(2))
    before = target.state()
    with pytest.raises(MemoryFileError, match="damaged|truncated|not a dynam3d memory"):
        target.load(path)
    after = target.state()
    for k in before:
        np.testing.assert_array_equal(before[k], after[k], err_msg=k)


def test_save_is_atomic_and_replaces_existing_file(tmp_path: Path):
    nets = OracleNetworks(16)
    mem = Memory(nets, "paper", MemoryConfig(feature_dim=16))
    drive(mem, range(2))
    path = mem.save(tmp_path / "m.d3m")
    drive(mem, range(2, 4))
    mem.save(path)
    assert [p.name for p in tmp_path.iterdir()] == ["m.d3m"]  # no temporary file left behind
    assert read_header(path)["summary"]["frames"] == 4
    with pytest.raises(MemoryFileError, match="no such memory file"):
        mem.load(tmp_path / "missing.d3m")
