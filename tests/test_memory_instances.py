"""Instances, zones, read-out and capacity on the box world with ground-truth segments (correctness)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from runtime.compat import CompatProfile, get_compat
from runtime.errors import ConfigError, FrameError, PoseError
from runtime.memory import Memory, MemoryConfig
from runtime.memory.instances import SIZE_CLASS_RATIO, SMALL_SET_POINTS, bounded_calls, size_classes
from runtime.memory.zones import cell_codes
from tests.test_memory_support import (
    Box,
    OracleNetworks,
    TorchNetworks,
    cell_labels,
    make_frame,
    onehot_features,
    pose_looking,
    room_boxes,
)

D = 32


def step(mem: Memory, boxes, T, i):
    frame = make_frame(boxes, T, i)
    labels = cell_labels(frame)
    return mem.update(frame, onehot_features(labels, mem.config.feature_dim), labels), frame


def gt_of_slots(mem: Memory, slots: np.ndarray) -> np.ndarray:
    return mem.store.features[slots].astype(np.float32).argmax(axis=1)


def purity_coverage(mem: Memory):
    """Purity: share of an instance's points from its majority GT object; coverage: share of a GT object's points
    that sit in its majority instance. Returns (mean purity, mean coverage, instance -> majority GT)."""
    majority, purities = {}, []
    for r in mem.instances.live_rows().tolist():
        gt = gt_of_slots(mem, mem.instances.members[r])
        ids, counts = np.unique(gt, return_counts=True)
        majority[r] = int(ids[counts.argmax()])
        purities.append(counts.max() / counts.sum())
    live = np.flatnonzero(mem.store.alive)
    gts, owners = gt_of_slots(mem, live), mem.store.instance[live]
    coverages = []
    for g in np.unique(gts).tolist():
        own = owners[gts == g]
        _, counts = np.unique(own, return_counts=True)
        coverages.append(counts.max() / own.size)
    return float(np.mean(purities)), float(np.mean(coverages)), majority


def test_static_scene_instances_match_gt_objects_one_to_one(record_property):
    objects = [b for b in room_boxes() if b.gid > 10]  # no walls: the background has no depth and is not stored
    nets = OracleNetworks(D)
    mem = Memory(nets, "paper", MemoryConfig(feature_dim=D))
    for i in range(16):
        step(mem, objects, pose_looking(0, 0, 0.6, yaw=2 * math.pi * i / 16, pitch_down=0.2), i)
    purity, coverage, majority = purity_coverage(mem)
    record_property("purity", purity)
    record_property("coverage", coverage)
    print(f"static scene: {len(majority)} instances, purity {purity:.3f}, coverage {coverage:.3f}")
    visible = set(np.unique(gt_of_slots(mem, np.flatnonzero(mem.store.alive))).tolist())
    assert visible == {11, 12, 13, 14}
    assert sorted(majority.values()) == sorted(visible)  # one instance per visible object, none split or missing
    assert purity == 1.0 and coverage == 1.0
    for r, g in majority.items():  # each instance sits on its object
        box = next(b for b in objects if b.gid == g)
        c = mem.instances.positions[r]
        assert np.all(c[:2] >= np.array(box.lo[:2]) - 1e-3) and np.all(c[:2] <= np.array(box.hi[:2]) + 1e-3)


def test_networks_are_called_batched_once_per_stage_and_size_class():
    nets = OracleNetworks(D)
    mem = Memory(nets, "paper", MemoryConfig(feature_dim=D))
    boxes = room_boxes()
    for i in range(6):
        before = dict(nets.calls)
        first = len(nets.instance_batches)
        stats, _ = step(mem, boxes, pose_looking(0, 0, 1.0, yaw=math.pi / 4 + 0.5 * i, pitch_down=0.3), i)
        assert stats.segments >= 2
        calls = {k: nets.calls[k] - before[k] for k in nets.calls}
        batches = nets.instance_batches[first:]
        sizes = [n for _, ns in batches for n in ns]
        # frame segments, merged re-encodings, partial-cull re-encodings: one call per stage and size class
        assert calls["encode_instances"] <= 3 * len(size_classes(np.array(sizes)))
        assert calls["discriminate"] <= 1 and calls["encode_zones"] <= 1
        for padded, ns in batches:  # no set is padded to more than twice its length (or the small-set floor)
            assert padded == max(ns) and all(padded <= max(SIZE_CLASS_RATIO * n, SMALL_SET_POINTS) for n in ns)


def test_size_classes_group_within_a_factor_of_two():
    sizes = np.array([2096, 5, 800, 1100, 300, 40, 1, 150, 64])
    classes = size_classes(sizes)
    grouped = [sorted(sizes[c].tolist(), reverse=True) for c in classes]
    assert grouped == [[2096, 1100], [800], [300, 150], [64, 40, 5, 1]]
    assert sorted(np.concatenate(classes).tolist()) == list(range(len(sizes)))
    assert [c.tolist() for c in size_classes(np.array([3, 3, 3]))] == [[0, 1, 2]]


def _classes_set_by_set(sizes, ratio=SIZE_CLASS_RATIO, small=SMALL_SET_POINTS):
    """The rule of `size_classes`, one set at a time: a set opens a new batch when the batch's largest has more
    than `small` points and the set times `ratio` is below it."""
    batches, top = [], 0
    for i in np.argsort(-np.asarray(sizes), kind="stable").tolist():
        if not batches or (top > small and sizes[i] * ratio < top):
            batches.append([])
            top = int(sizes[i])
        batches[-1].append(i)
    return batches


def _calls_set_by_set(sizes, idx, max_pairs):
    """The rule of `bounded_calls`, one set at a time: a call ends before the set that would take it past
    `max_pairs` padded pairs (its length x (its largest + 1)^2)."""
    out, start, top = [], 0, 0
    for j, i in enumerate(idx.tolist()):
        if j > start and (j - start + 1) * (top + 1) ** 2 > max_pairs:
            out.append(idx[start:j].tolist())
            start = j
        if j == start:
            top = int(sizes[i])
    out.append(idx[start:].tolist())
    return out


def test_size_classes_and_bounded_calls_follow_their_rule_set_by_set():
    rng = np.random.default_rng(7)
    for trial in range(300):
        n = int(rng.integers(1, 80))
        hi = int(rng.choice([70, 300, 3000]))
        sizes = rng.integers(1, hi, n) if trial % 3 else rng.choice([1, 32, 64, 65, 128, 129, 2048], n)
        classes = size_classes(sizes)
        assert [c.tolist() for c in classes] == _classes_set_by_set(sizes)
        for cls in classes:
            for max_pairs in (2049 * 2049, 100 * 100, 1):
                got = [c.tolist() for c in bounded_calls(sizes, cls, max_pairs)]
                assert got == _calls_set_by_set(sizes, cls, max_pairs)


def test_dynamic_scene_moved_object_is_culled_discarded_and_found_at_new_place():
    boxes = room_boxes()
    nets = OracleNetworks(D)
    mem = Memory(nets, "paper", MemoryConfig(feature_dim=D))
    look_old = pose_looking(0, 0, 1.0, yaw=math.pi / 4, pitch_down=0.3)
    for i in range(3):
        step(mem, boxes, look_old, i)

    def instances_of(gid):
        return [r for r in mem.instances.live_rows().tolist()
                if np.bincount(gt_of_slots(mem, mem.instances.members[r]), minlength=D).argmax() == gid]

    (old_row,) = instances_of(11)
    old_centre = mem.instances.positions[old_row].copy()
    old_cell = int(cell_codes(old_centre[None], 2.0)[0])
    assert old_cell in mem.zone_of_cell
    moved = [b for b in boxes if b.gid != 11] + [Box(11, (-0.9, 1.6, 0), (-0.3, 2.2, 0.8))]
    # first view of the former place (2.5 m away, within Delta = 3 m) after the move
    stats, _ = step(mem, moved, look_old, 3)
    assert stats.culled > 0 and stats.discarded >= 1
    live = np.flatnonzero(mem.store.alive)
    assert not np.any(gt_of_slots(mem, live) == 11)  # every point of the object at its old place is gone
    assert not mem.instances.alive[old_row] or instances_of(11) == []
    assert all(old_row not in mem.zones.members[z] for z in mem.zone_of_cell.values())
    step(mem, moved, pose_looking(0, 0, 1.0, yaw=math.radians(110), pitch_down=0.3), 4)
    (new_row,) = instances_of(11)
    c = mem.instances.positions[new_row]
    assert -0.9 <= c[0] <= -0.3 and 1.6 <= c[1] <= 2.2


def keeping_walls(name: str) -> CompatProfile:
    """The profile with wall-like boxes kept as instances: these tests use walls as their objects (issue 18)."""
    return replace(get_compat(name), background="keep")


def test_zone_is_removed_when_its_last_instance_is_discarded():
    obj = Box(11, (1.5, -0.3, 0.1), (2.1, 0.3, 0.7))
    backdrop = Box(2, (4.4, -4, -2), (4.6, 4, 3))
    mem = Memory(OracleNetworks(D), keeping_walls("paper"), MemoryConfig(feature_dim=D))
    T = pose_looking(0, 0, 0.4, yaw=0.0)
    step(mem, [obj, backdrop], T, 0)
    cell = int(cell_codes(np.array([[1.8, 0.0, 0.4]]), 2.0)[0])
    z = mem.zone_of_cell[cell]
    assert len(mem.zones.members[z]) == 1 and len(mem.zone_of_cell) == 2
    np.testing.assert_allclose(mem.zones.positions[z], mem.instances.positions[mem.zones.members[z][0]], atol=1e-6)
    stats, _ = step(mem, [backdrop], T, 1)  # the object is gone: its points are culled, instance and zone removed
    assert stats.discarded == 1 and stats.zones_removed == 1
    assert cell not in mem.zone_of_cell and len(mem.zone_of_cell) == 1


@pytest.mark.parametrize("profile", ["reference", "paper"])
def test_partial_cull_keeps_or_reencodes_by_profile(profile):
    nets = TorchNetworks(64)
    mem = Memory(nets, keeping_walls(profile), MemoryConfig(feature_dim=64))
    wall = [Box(5, (2.0, -1.5, -1.0), (2.2, 1.5, 3.0))]
    T = pose_looking(0, 0, 1.0, yaw=0.0)
    frame = make_frame(wall, T, 0)
    labels = cell_labels(frame)
    feats = np.random.default_rng(0).standard_normal((576, 64)).astype(np.float16)
    mem.update(frame, feats, labels)
    (row,) = mem.instances.live_rows().tolist()
    feat0, centre0 = mem.instances.features[row].copy(), mem.instances.positions[row].copy()
    # turn 30 degrees left: the right part of the wall stays in view and is culled; store nothing new
    T2 = pose_looking(0, 0, 1.0, yaw=math.radians(30))
    stats = mem.update(make_frame(wall, T2, 1), feats, np.full((24, 24), -1))
    assert stats.culled > 0 and stats.discarded == 0 and mem.instances.alive[row]
    if profile == "reference":  # §11 row 12: feature and centre kept
        np.testing.assert_array_equal(mem.instances.features[row], feat0)
        np.testing.assert_array_equal(mem.instances.positions[row], centre0)
    else:
        m = mem.instances.members[row]
        np.testing.assert_allclose(mem.instances.positions[row], mem.store.positions[m].mean(axis=0), atol=1e-5)
        assert mem.instances.positions[row][1] < centre0[1] - 0.1  # the remaining points lie to the right (-y)
        assert not np.allclose(mem.instances.features[row], feat0)


def test_readout_agent_frame_radius_and_creation_order():
    objects = [b for b in room_boxes() if b.gid > 10]
    nets = OracleNetworks(D)
    mem = Memory(nets, "paper", MemoryConfig(feature_dim=D))
    for i in range(8):
        step(mem, objects, pose_looking(0, 0, 0.6, yaw=2 * math.pi * i / 8, pitch_down=0.2), i)
    T = pose_looking(0, 0, 0.6, yaw=math.pi / 4)
    frame = make_frame(objects, T, 50)
    out = mem.readout(frame)
    assert list(out.instance_ids) == list(mem.instances.live_rows())  # all within 5 m, creation order
    k = [i for i, r in enumerate(out.instance_ids) if
         np.bincount(gt_of_slots(mem, mem.instances.members[r]), minlength=D).argmax() == 11][0]
    right, fwd, up = out.instance_positions[k]
    c = mem.instances.positions[out.instance_ids[k]]
    assert fwd == pytest.approx(math.hypot(c[0], c[1]) * math.cos(math.atan2(c[1], c[0]) - math.pi / 4), abs=1e-4)
    assert abs(right) < 0.3 and up == pytest.approx(c[2] - 0.6, abs=1e-5)
    far = mem.readout(make_frame(objects, pose_looking(30, 0, 0.6, yaw=0), 51))
    assert far.instance_ids.size == 0 and far.zone_ids.size == len(mem.zones)  # zones within 100 m


def test_capacity_evicts_oldest_points_first():
    boxes = room_boxes()
    nets = OracleNetworks(D)
    mem = Memory(nets, "paper", MemoryConfig(feature_dim=D, max_points=1000))
    inserted, evicted = [], 0
    for i in range(3):  # views 90 degrees apart: they do not cull each other
        stats, _ = step(mem, boxes, pose_looking(0, 0, 1.0, yaw=math.pi / 2 * i, pitch_down=0.2), i)
        assert stats.culled == 0 and mem.store.n_alive <= 1000
        inserted.append(stats.inserted)
        evicted += stats.evicted
    assert sum(inserted) > 1000 and evicted == sum(inserted) - 1000
    live = np.flatnonzero(mem.store.alive)
    per_frame = np.bincount(mem.store.seq[live], minlength=3)
    assert per_frame[2] == inserted[2]  # the newest frame is complete
    assert per_frame[0] == 0 or per_frame[1] == inserted[1]  # older frames go first
    assert per_frame.sum() == 1000
    for r in mem.instances.live_rows().tolist():  # instances hold only live points
        assert mem.store.alive[mem.instances.members[r]].all()


def test_bad_inputs_raise_clear_errors():
    nets = OracleNetworks(D)
    mem = Memory(nets, "paper", MemoryConfig(feature_dim=D))
    frame = make_frame(room_boxes(), pose_looking(0, 0, 1, 0), 0)
    with pytest.raises(FrameError, match="patch features"):
        mem.update(frame, np.zeros((100, D)), np.zeros((24, 24), int))
    with pytest.raises(FrameError, match="segment map"):
        mem.update(frame, np.zeros((576, D)), np.zeros((24, 24), float))
    frame.T_world_cam = None
    with pytest.raises(PoseError, match="no pose"):
        mem.update(frame, np.zeros((576, D)), np.zeros((24, 24), int))
    with pytest.raises(ConfigError, match="feature_dim"):
        Memory(nets, "paper", MemoryConfig(feature_dim=16))
    with pytest.raises(ConfigError, match="cull_near_m"):
        MemoryConfig(cull_near_m=4.0)
    with pytest.raises(ConfigError, match="compat profile"):
        Memory(nets, "nonsense")


def test_bounded_calls_cap_point_pairs_per_call_and_keep_every_set_once():
    sizes = np.array([2048, 2000, 1100, 1030, 1500, 40, 3])
    for cls in size_classes(sizes):
        calls = bounded_calls(sizes, cls, max_pairs=2049 * 2049)
        assert np.concatenate(calls).tolist() == cls.tolist()  # same sets, same order
        for c in calls:
            assert c.size == 1 or c.size * (sizes[c].max() + 1) ** 2 <= 2049 * 2049
    assert [c.tolist() for c in bounded_calls(np.array([5000, 4000]), np.array([0, 1]), max_pairs=100)] == [[0], [1]]
