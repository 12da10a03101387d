"""Issue 18: floor/wall/ceiling segments are found per segment; `reference` keeps them as instances, `paper` drops
them from the instance layer (their points stay stored and culled)."""

from __future__ import annotations

import math

import numpy as np

from runtime.memory import Memory, MemoryConfig
from runtime.memory.background import background_segments, structure_mask
from tests.test_memory_support import OracleNetworks, cell_labels, make_frame, onehot_features, pose_looking, room_boxes

D = 32


def grid(xs, ys, zs) -> np.ndarray:
    return np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), -1).reshape(-1, 3)


def test_structure_test_on_constructed_surfaces():
    floor = grid(np.linspace(0, 2, 10), np.linspace(0, 2, 10), [0.01])
    wall = grid(np.linspace(0, 3, 12), [4.0], np.linspace(0.2, 2.4, 10))
    shelf_face = grid(np.linspace(0, 1.0, 8), [4.0], np.linspace(0.0, 1.8, 10))  # tall but furniture-sized
    box = grid(np.linspace(1, 1.4, 5), np.linspace(1, 1.4, 5), np.linspace(0.2, 0.6, 5))
    ceiling = grid(np.linspace(0, 2, 6), np.linspace(0, 2, 6), [2.5])
    assert structure_mask(floor, cam_z_world=1.2, floor_z_m=0.0).all()
    assert structure_mask(wall, 1.2, 0.0).all()
    assert structure_mask(ceiling, 1.2, 0.0).all()
    assert not structure_mask(box, 1.2, 0.0).any()
    assert not structure_mask(shelf_face[shelf_face[:, 2] > 0.1], 1.2, 0.0).any()
    # dz: memory-frame heights (camera height dropped, camera at z = 0) are lifted back to the world
    got = background_segments([floor - [0, 0, 1.2], box - [0, 0, 1.2]], dz=1.2, cam_z_world=1.2, floor_z_m=0.0)
    assert got.tolist() == [True, False]


def run_room(profile: str) -> tuple[Memory, list[int]]:
    mem = Memory(OracleNetworks(D), profile, MemoryConfig(feature_dim=D))
    bg_points = []
    for i in range(4):
        T = pose_looking(0, 0, 1.0, yaw=math.pi / 4 + math.pi / 2 * i, pitch_down=0.35)
        frame = make_frame(room_boxes(), T, i)
        labels = cell_labels(frame)
        bg_points.append(mem.update(frame, onehot_features(labels, D), labels).background_points)
    return mem, bg_points


def majority_ids(mem: Memory) -> list[int]:
    out = []
    for r in mem.instances.live_rows().tolist():
        m = mem.instances.members[r]
        out.append(int(np.bincount(mem.store.features[m].astype(np.float32).argmax(axis=1)).argmax()))
    return sorted(out)


def test_paper_drops_structure_from_the_instance_layer_reference_keeps_it():
    paper, bg_paper = run_room("paper")
    ref, bg_ref = run_room("reference")
    assert min(bg_paper) > 0 and min(bg_ref) > 0
    objects = {11, 12, 13, 14}
    assert set(majority_ids(paper)) <= objects and set(majority_ids(paper)) == objects
    assert {1, 2, 3, 4, 9} & set(majority_ids(ref))  # walls/floor are instances in the reference profile
    # structure points are stored (obstacles, culling) and flagged. Only in paper are the positions true: the
    # reference's depth from the first image row (§1.2 step 2) puts points where they are not, so flags there are weak
    live = np.flatnonzero(paper.store.alive)
    ids = paper.store.features[live].astype(np.float32).argmax(axis=1)
    flagged = paper.store.background[live]
    assert flagged[np.isin(ids, [1, 2, 3, 4, 9])].mean() > 0.95
    assert not flagged[np.isin(ids, list(objects))].any()
    live = np.flatnonzero(paper.store.alive & paper.store.background)
    assert (paper.store.instance[live] == -1).all()


def test_background_flags_survive_save_and_load(tmp_path):
    mem, _ = run_room("paper")
    path = mem.save(tmp_path / "m.d3m")
    back = Memory(OracleNetworks(D), "paper", MemoryConfig(feature_dim=D))
    back.load(path)
    np.testing.assert_array_equal(back.store.background, mem.store.background)
