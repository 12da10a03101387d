"""The memory on the recorded sim fixtures (correctness): GT masks as segments, an oracle merge.

Segments: each 24x24 cell takes the ground-truth id of the full-resolution pixel that holds its centre
(`CropGeometry.cell_pixels_full`, the pixel the memory reads the cell's depth from and that perception's
`labels_to_cells` samples); background (id 0: floor, walls) is label -1, not stored. Networks: the torch instance
and zone encoders of `models/` (random weights) behind `GtOracle`, whose `discriminate` says "merge" iff the majority
GT ids of the two instances agree. The oracle carries the GT id from the segments it was fed, not from memory
internals: every patch feature is a random vector registered with its cell's label, so an encoder call knows the
labels of its point set, and the embedding it returns is registered with their majority.

Evaluation (from the memory's contents after the run; a point's label is the label its cell was fed with):
- purity of an instance: share of its points carrying its majority label (floor 1.0: the oracle never merges
  two objects, so anything less is a memory bookkeeping bug);
- coverage of an object: share of its live points that sit in its largest instance;
- geometric purity (paper profile): share of an instance's points inside its object's bounding box + 0.1 m.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("pybullet", reason="needs the [sim] extra")

from runtime.compat import CompatProfile, get_compat
from runtime.geometry.crop import CropGeometry
from runtime.memory import Memory, MemoryConfig
from runtime.sources import TumFolder
from sim.scenarios import build_scenario
from sim.world import SimWorld
from tests.conftest import DATA
from tests.test_memory_support import TorchNetworks, assert_same_state

W = 64  # feature width of the torch networks (the memory logic does not depend on it)
MIN_CELLS = 2  # an object is "visible" when it covers at least this many labelled cells in some frame
CULL_FAR_M = 3.0  # Delta of Eq. 2, restated here so the in-view test below shares no code with the memory
BOX_MARGIN_M = 0.1


class GtOracle:
    """`MemoryNetworks`: torch encoders, and a discriminator that merges iff the majority GT ids agree."""

    def __init__(self, inner: TorchNetworks) -> None:
        self.inner = inner
        self.feature_dim = inner.feature_dim
        self.label_of_feature: dict[bytes, int] = {}
        self.label_of_embedding: dict[bytes, int] = {}
        self.pairs = 0

    def fingerprint(self) -> str:
        return "gt-oracle+" + self.inner.fingerprint()

    def register(self, features: np.ndarray, labels: np.ndarray) -> None:
        for f, g in zip(features, labels.reshape(-1).tolist(), strict=True):
            self.label_of_feature[f.astype(np.float16).tobytes()] = int(g)

    def labels_of(self, features: np.ndarray) -> np.ndarray:
        return np.array([self.label_of_feature[f.astype(np.float16).tobytes()] for f in features], np.int64)

    def encode_instances(self, features, pos_features, mask):
        out = self.inner.encode_instances(features, pos_features, mask)
        for b in range(features.shape[0]):
            ids, counts = np.unique(self.labels_of(features[b, mask[b]]), return_counts=True)
            self.label_of_embedding[out[b].astype(np.float32).tobytes()] = int(ids[counts.argmax()])
        return out

    def encode_zones(self, features, pos_features, mask):
        return self.inner.encode_zones(features, pos_features, mask)

    def embedding_label(self, embedding: np.ndarray) -> int:
        return self.label_of_embedding[np.asarray(embedding, np.float32).tobytes()]

    def discriminate(self, old_features, new_features, delta):
        self.pairs += old_features.shape[0]
        pairs = zip(old_features, new_features, strict=True)
        same = np.array([self.embedding_label(a) == self.embedding_label(b) for a, b in pairs], bool)
        return np.stack([~same, same], axis=1).astype(np.float32)


def gt_cells(frame) -> tuple[np.ndarray, CropGeometry]:
    """[24,24] GT id per cell (pixel holding the cell centre) and the frame's crop geometry."""
    geometry = CropGeometry.for_image(frame.width, frame.height)
    u, v = geometry.cell_pixels_full()
    return frame.instance_mask[v, u].astype(np.int64), geometry


def feed(mem: Memory, oracle: GtOracle, frame):
    """One update with GT segments and random patch features that carry the cell labels (seeded by frame index)."""
    labels, geometry = gt_cells(frame)
    feats = np.random.default_rng([7, frame.index]).standard_normal((576, W)).astype(np.float16)
    oracle.register(feats, labels)
    stats = mem.update(frame, feats, np.where(labels > 0, labels, -1), geometry)
    return stats, labels


def instance_labels(mem: Memory, oracle: GtOracle) -> dict[int, int]:
    """Live instance row -> the majority GT id the oracle registered with its current feature."""
    return {int(r): oracle.embedding_label(mem.instances.features[r]) for r in mem.instances.live_rows()}


def live_points_of(mem: Memory, oracle: GtOracle, gid: int) -> np.ndarray:
    live = np.flatnonzero(mem.store.alive[: mem.store.high_water])
    return live[oracle.labels_of(mem.store.features[live]) == gid]


def purity_coverage(mem: Memory, oracle: GtOracle) -> tuple[dict[int, float], dict[int, float], dict[int, int]]:
    """(purity per instance row, coverage per GT id, instance row -> majority GT id of its points)."""
    purity, majority = {}, {}
    for r in mem.instances.live_rows().tolist():
        lab = oracle.labels_of(mem.store.features[mem.instances.members[r]])
        ids, counts = np.unique(lab, return_counts=True)
        majority[r] = int(ids[counts.argmax()])
        purity[r] = float(counts.max() / counts.sum())
    live = np.flatnonzero(mem.store.alive[: mem.store.high_water])
    labels, owners = oracle.labels_of(mem.store.features[live]), mem.store.instance[live]
    coverage = {}
    for g in np.unique(labels).tolist():
        _, counts = np.unique(owners[labels == g], return_counts=True)
        coverage[g] = float(counts.max() / counts.sum())
    return purity, coverage, majority


def in_box(points: np.ndarray, obj, margin_m: float = BOX_MARGIN_M) -> np.ndarray:
    lo = np.asarray(obj.position) - np.asarray(obj.size) / 2 - margin_m
    hi = np.asarray(obj.position) + np.asarray(obj.size) / 2 + margin_m
    return np.all((points >= lo) & (points <= hi), axis=1)


def centre_in_view(T_world_cam: np.ndarray, K: np.ndarray, width: int, height: int, xyz) -> bool:
    """Independent of the memory: the world point projects into the image with 0 < z_cam < 3 m."""
    p = np.linalg.inv(T_world_cam) @ np.array([*xyz, 1.0])
    if not 0.0 < p[2] < CULL_FAR_M:
        return False
    u, v = K[0, 0] * p[0] / p[2] + K[0, 2], K[1, 1] * p[1] / p[2] + K[1, 2]
    return bool(-0.5 <= u < width - 0.5 and -0.5 <= v < height - 0.5)


@pytest.fixture(scope="module")
def torch_nets() -> TorchNetworks:
    return TorchNetworks(W, seed=3)


@pytest.fixture(scope="module")
def world():
    w = SimWorld(seed=0, width=320, height=240)  # the fixtures' layout (tests/data/README.md: seed 0, 320x240)
    yield w
    w.close()


def run_static(torch_nets: TorchNetworks, profile: str | CompatProfile):
    oracle = GtOracle(torch_nets)
    mem = Memory(oracle, profile, MemoryConfig(feature_dim=W))
    src = TumFolder(DATA / "static")
    cells: dict[int, int] = {}  # GT id -> most labelled cells with valid depth in one frame
    for i in range(len(src)):
        frame = src.frame(i)
        _, labels = feed(mem, oracle, frame)
        for g, c in zip(*np.unique(labels[labels > 0], return_counts=True), strict=True):
            cells[int(g)] = max(cells.get(int(g), 0), int(c))
    return mem, oracle, cells


@pytest.fixture(scope="module")
def static_runs(torch_nets):
    return {p: run_static(torch_nets, p) for p in ("paper", "reference")}


def test_static_fixture_paper_instances_match_gt_objects_one_to_one(static_runs, world, record_property):
    mem, oracle, cells = static_runs["paper"]
    visible = {g for g, c in cells.items() if c >= MIN_CELLS}
    assert len(visible) >= 8, f"the static fixture should show most of the 10 objects, saw {sorted(cells)}"
    purity, coverage, majority = purity_coverage(mem, oracle)
    record_property("paper_purity_min", min(purity.values()))
    record_property("paper_coverage_min", min(coverage.values()))
    mean_cov = float(np.mean(list(coverage.values())))
    print(f"static/paper: {len(majority)} instances for {len(visible)} visible objects; purity min "
          f"{min(purity.values()):.3f}, coverage min {min(coverage.values()):.3f} (mean {mean_cov:.3f})")
    assert sorted(majority.values()) == sorted(visible)  # one instance per visible object, no split, no phantom
    assert instance_labels(mem, oracle) == majority  # the features agree with the members (no id mix-up)
    assert min(purity.values()) == 1.0
    assert min(coverage.values()) == 1.0
    geo = []
    for r, g in majority.items():
        obj = world.object(g)
        pts = mem.store.positions[mem.instances.members[r]]
        geo.append(float(in_box(pts, obj).mean()))
        c = mem.instances.positions[r]
        assert in_box(c[None], obj)[0], f"instance of {obj.name} centred at {c}, object at {obj.position}"
    record_property("paper_geometric_purity_min", min(geo))
    print(f"static/paper: geometric purity min {min(geo):.3f}")
    assert min(geo) >= 0.95


def test_static_fixture_reference_profile_bounded_over_segmentation(static_runs, torch_nets, record_property):
    """Reference: 24x24 depth from the crop's first pixel row (every cell of grid row r at one depth) and camera
    height dropped, so an object's 3D centre moves with the view and its own instance can fall out of the K = 2
    proposals: a second instance of the same object appears (measured: with `depth24_from_first_row` off, the
    reference profile is one-to-one; with only the camera height kept, it is not). What still holds: no instance
    mixes objects, every visible object has an instance, none has more than two, and the largest holds most of each
    object's points."""
    mem, oracle, cells = static_runs["reference"]
    visible = {g for g, c in cells.items() if c >= MIN_CELLS}
    purity, coverage, majority = purity_coverage(mem, oracle)
    per_object = {g: list(majority.values()).count(g) for g in visible}
    mean_cov = float(np.mean(list(coverage.values())))
    record_property("reference_instances", len(majority))
    record_property("reference_coverage_mean", mean_cov)
    print(f"static/reference: {len(majority)} instances for {len(visible)} visible objects {per_object}; purity min "
          f"{min(purity.values()):.3f}, coverage min {min(coverage.values()):.3f} (mean {mean_cov:.3f})")
    assert set(majority.values()) == visible
    assert instance_labels(mem, oracle) == majority
    assert min(purity.values()) == 1.0
    assert max(per_object.values()) <= 2
    assert len(majority) <= 1.3 * len(visible)
    assert mean_cov >= 0.8
    # the cause is the first-row depth: the same run with centre-pixel depth is one-to-one again
    fixed = dataclasses.replace(get_compat("reference"), depth24_from_first_row=False)
    mem, oracle, _ = run_static(torch_nets, fixed)
    assert sorted(purity_coverage(mem, oracle)[2].values()) == sorted(visible)


def expected_culled(points_world: np.ndarray, frame, margin_m: float = 0.01) -> np.ndarray:
    """Eq. 2 written out independently (no memory code): True where a point lies clearly inside
    0 < z_c < min(d(u, v) + 0.1, 3) at its nearest pixel, by `margin_m` so float rounding cannot flip it."""
    T = np.linalg.inv(frame.T_world_cam)
    p = points_world.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    out = np.zeros(len(p), bool)
    for k, (x, y, z) in enumerate(p):
        if not margin_m < z < CULL_FAR_M - margin_m:
            continue
        u = int(np.floor(frame.K[0, 0] * x / z + frame.K[0, 2] + 0.5))
        v = int(np.floor(frame.K[1, 1] * y / z + frame.K[1, 2] + 0.5))
        if 0 <= u < frame.width and 0 <= v < frame.height:
            d = float(frame.depth_m[v, u])
            out[k] = d > 0 and z < d + 0.1 - margin_m
    return out


def surviving(mem: Memory, oracle: GtOracle, gid: int, points: np.ndarray) -> np.ndarray:
    """Which of `points` (positions of object gid's points before an update) are still stored after it."""
    now = {p.tobytes() for p in mem.store.positions[live_points_of(mem, oracle, gid)]}
    return np.array([p.tobytes() in now for p in points], bool)


def test_dynamic_fixture_removed_object_culled_and_moved_object_relocated(torch_nets, world, record_property):
    """Paper profile (its memory frame is the world frame, so "the object's place" can be checked in metres)."""
    scenario = build_scenario("dynamic", world, num_frames=40)
    info, away = scenario.info, scenario.marks["away"]
    removed, moved = world.object(info["removed_id"]), world.object(info["moved_id"])  # positions before the edits
    src = TumFolder(DATA / "dynamic")
    assert len(src) == len(scenario)
    seen = [set(np.unique(src.frame(i).instance_mask).tolist()) for i in range(len(src))]
    assert any(removed.id in ids for ids in seen[:away]) and any(moved.id in ids for ids in seen[away:])
    oracle = GtOracle(torch_nets)
    mem = Memory(oracle, "paper", MemoryConfig(feature_dim=W))
    moved_to = np.array([*info["moved_to_xy"], moved.position[2]])
    first_removed_view = first_old_place_view = None
    partial_cull_frames = []
    checked = {removed.id: 0, moved.id: 0}
    for i in range(len(src)):
        frame = src.frame(i)
        # the fixture is this scenario: same GT camera pose, and the removal shows in the GT masks
        world.set_base_pose(*scenario.poses[i])
        np.testing.assert_allclose(frame.T_world_cam, world.T_world_cam, atol=1e-6)
        after = i >= away
        if after:
            assert removed.id not in np.unique(frame.instance_mask)
        view = [after and centre_in_view(frame.T_world_cam, frame.K, frame.width, frame.height, o.position)
                for o in (removed, moved)]
        old = {o.id: mem.store.positions[live_points_of(mem, oracle, o.id)] for o in (removed, moved)}
        old_at_place = {o.id: old[o.id][in_box(old[o.id], o)] for o in (removed, moved)}
        removed_rows = [r for r, g in instance_labels(mem, oracle).items() if g == removed.id]
        stats, _ = feed(mem, oracle, frame)
        if after:  # every point of the two objects' former places that Eq. 2 says is in view is gone
            for o in (removed, moved):
                pts = old_at_place[o.id]
                gone = ~surviving(mem, oracle, o.id, pts)
                must = expected_culled(pts, frame)
                checked[o.id] += int(must.sum())
                assert np.all(gone[must]), f"frame {i}: {int((~gone[must]).sum())} in-view points of {o.name} kept"
                if must.any() and not must.all():
                    partial_cull_frames.append((o.id, i))
        if view[0] and first_removed_view is None:
            first_removed_view = i
            assert old[removed.id].size > 0 and len(removed_rows) == 1, "the removed object left the memory too early"
            assert live_points_of(mem, oracle, removed.id).size == 0, f"frame {i}: removed object's points survive"
            assert stats.discarded >= 1 and removed.id not in instance_labels(mem, oracle).values()
        if view[1] and first_old_place_view is None:
            first_old_place_view = i
    assert first_removed_view is not None and first_old_place_view is not None
    assert min(checked.values()) > 0, f"Eq. 2 never applied to the objects' former places: {checked}"
    record_property("removed_culled_at_frame", first_removed_view)
    print(f"dynamic: removed id {removed.id} culled at frame {first_removed_view} (edit at {away}); old place of "
          f"id {moved.id} first in view at {first_old_place_view}; partial culls {partial_cull_frames}, "
          f"points checked {checked}")
    left = mem.store.positions[live_points_of(mem, oracle, moved.id)]
    assert not in_box(left, moved).any(), "points at the moved object's old place survived the look back"
    rows = [r for r, g in instance_labels(mem, oracle).items() if g == moved.id]
    assert len(rows) == 1, f"moved object should end as one instance, got {len(rows)}"
    centre = mem.instances.positions[rows[0]]
    half = np.asarray(moved.size) / 2 + BOX_MARGIN_M
    assert np.all(np.abs(centre[:2] - moved_to[:2]) <= half[:2]), f"instance at {centre}, moved to {moved_to}"
    assert removed.id not in instance_labels(mem, oracle).values()


@pytest.mark.parametrize("profile", ["paper", "reference"])
def test_static_fixture_save_load_keep_updating_is_bit_exact(static_runs, torch_nets, tmp_path, profile):
    straight, _, _ = static_runs[profile]  # the same 40 frames, never saved
    oracle = GtOracle(torch_nets)
    first = Memory(oracle, profile, MemoryConfig(feature_dim=W))
    src = TumFolder(DATA / "static")
    split = len(src) // 2
    for i in range(split):
        feed(first, oracle, src.frame(i))
    path = first.save(tmp_path / "static.d3m")
    resumed = Memory(oracle, profile, MemoryConfig(feature_dim=W))
    resumed.load(path)
    assert_same_state(first, resumed)
    for i in range(split, len(src)):
        feed(resumed, oracle, src.frame(i))
    assert_same_state(straight, resumed)
    ra, rb = straight.readout(), resumed.readout()
    np.testing.assert_array_equal(ra.instance_features, rb.instance_features)
    np.testing.assert_array_equal(ra.zone_features, rb.zone_features)
