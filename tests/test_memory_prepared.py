"""The memory geometry and depth summary made ahead by a reader thread: same memory as without, used only for its
own frame's depth, intrinsics, pose and grid."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from runtime.compat import get_compat
from runtime.errors import FrameError
from runtime.frames.frame import DEPTH_STATS_KEY, Frame
from runtime.frames.prepare import chain_prepares
from runtime.memory.frame_geometry import KEY, grid_for, prepared_frame_geometry
from runtime.memory.grid import cell_geometry, memory_pose
from runtime.memory.memory import Memory
from runtime.perception.clip_input import prepare_clip_input, prepared_clip_input
from runtime.sources.read_ahead import ReadAhead
from runtime.sources.tum import TumFolder
from tests.conftest import REPO
from tests.test_memory_support import (
    OracleNetworks,
    assert_same_state,
    cell_labels,
    make_frame,
    onehot_features,
    pose_looking,
    room_boxes,
)

STATIC = REPO / "tests" / "data" / "static"


def _walk(n: int = 6) -> list[Frame]:
    """A camera turning and moving through the box room."""
    return [make_frame(room_boxes(), pose_looking(0.3 * i - 1.0, 0.1 * i, 1.2, 0.5 * i, 0.2), index=i)
            for i in range(n)]


@pytest.mark.parametrize("profile", ["reference", "paper"])
def test_prepared_geometry_gives_the_same_memory(profile: str) -> None:
    plain, ahead = Memory(OracleNetworks(32), profile), Memory(OracleNetworks(32), profile)
    for f in _walk():
        g = replace(f, prepared={})
        ahead.prepare(g)
        assert KEY in g.prepared and DEPTH_STATS_KEY in g.prepared
        labels = cell_labels(f)
        feats = onehot_features(labels, 32)
        plain.update(f, feats, labels.reshape(24, 24))
        ahead.update(g, feats, labels.reshape(24, 24))
        assert ahead.last_geometry is g.prepared[KEY].cells, "the prepared geometry was used, not remade"
        np.testing.assert_array_equal(plain.last_geometry.points_mem, ahead.last_geometry.points_mem)
        np.testing.assert_array_equal(plain.last_geometry.patch_pos_features(),
                                      ahead.last_geometry.patch_pos_features())
    assert_same_state(plain, ahead)


def test_geometry_made_for_another_depth_pose_or_intrinsics_is_not_used() -> None:
    profile = get_compat("reference")
    memory = Memory(OracleNetworks(32), profile)
    frame = memory.prepare(_walk(2)[1])
    grid = grid_for(frame.height, frame.width, 24)
    T = memory_pose(frame, profile)
    assert prepared_frame_geometry(frame, T, profile, 0.0, grid) is frame.prepared[KEY].cells

    moved = replace(frame, T_world_cam=pose_looking(0.0, 0.0, 1.2, 1.0))  # same `prepared` dict, another pose
    assert prepared_frame_geometry(moved, memory_pose(moved, profile), profile, 0.0, grid) is None
    redepth = replace(frame, depth_m=frame.depth_m.copy())  # equal values, not the array it was made from
    assert prepared_frame_geometry(redepth, T, profile, 0.0, grid) is None
    rescaled = replace(frame, K=frame.K * np.array([[1.1], [1.1], [1.0]]))
    assert prepared_frame_geometry(rescaled, T, profile, 0.0, grid) is None
    assert prepared_frame_geometry(frame, T, get_compat("paper"), 0.0, grid) is None
    assert prepared_frame_geometry(frame, T, profile, 0.0, grid_for(frame.height, frame.width, 12)) is None

    # a memory fed the moved frame back-projects it with its own pose, as if nothing had been prepared
    memory.update(moved, onehot_features(cell_labels(moved), 32), cell_labels(moved).reshape(24, 24))
    want = cell_geometry(moved, memory_pose(moved, profile), profile, grid)
    np.testing.assert_array_equal(memory.last_geometry.points_mem, want.points_mem)


def test_frame_without_a_pose_gets_only_its_depth_summary() -> None:
    memory = Memory(OracleNetworks(32), "reference")
    frame = replace(_walk(1)[0], T_world_cam=None, prepared={})
    memory.prepare(frame)
    assert KEY not in frame.prepared, "the loop joins the pose later; no geometry can be made yet"
    stats = frame.prepared[DEPTH_STATS_KEY]
    assert stats.valid_fraction == np.count_nonzero(frame.depth_m > 0) / frame.depth_m.size
    assert stats.max_m == float(frame.depth_m.max())


def test_depth_summary_follows_the_depth_array() -> None:
    depth = np.full((60, 80), 2.0, np.float32)
    depth[:30] = np.nan  # NaN, inf and negative depth are cleaned to 0 on construction
    depth[40, 0], depth[50, 1] = np.inf, -3.0
    frame = Frame(rgb=np.zeros((60, 80, 3), np.uint8), depth_m=depth, K=np.eye(3), stamp_s=0.0, depth_scale_m=0.001)
    assert frame.valid_depth_fraction == (30 * 80 - 2) / (60 * 80)
    assert frame.depth_stats().max_m == 2.0, "the inf pixel is invalid, not the farthest depth"
    assert frame.depth_stats() is frame.depth_stats(), "computed once per depth array"
    frame.depth_m = np.zeros_like(frame.depth_m)
    assert frame.valid_depth_fraction == 0.0 and frame.depth_stats().max_m == 0.0
    with pytest.raises(FrameError, match="0.0% of depth pixels are valid"):
        frame.require_depth()


def test_chained_prepares_run_in_order_and_a_failing_step_keeps_what_came_before() -> None:
    order: list[str] = []

    def first(frame: Frame) -> None:
        order.append("first")
        frame.prepared["first"] = True

    def broken(frame: Frame) -> None:
        order.append("broken")
        raise FrameError("cannot prepare")

    def never(frame: Frame) -> None:
        order.append("never")

    assert chain_prepares(None, None) is None
    chained = chain_prepares(first, None, broken, never)
    frame = _walk(1)[0]
    with pytest.raises(FrameError):
        chained(frame)
    assert order == ["first", "broken"] and frame.prepared["first"] is True

    # through a reader: the frames are still delivered, with what the steps before the failure attached
    with ReadAhead(TumFolder(STATIC), depth=2, prepare=chained) as ahead:
        got = [ahead.read(5.0) for _ in range(3)]
    assert [g.index for g in got] == [0, 1, 2] and all(g.prepared.get("first") for g in got)


def test_replay_prepares_clip_input_and_memory_geometry_together() -> None:
    memory = Memory(OracleNetworks(32), "reference")
    prepare = chain_prepares(prepare_clip_input, memory.prepare)
    with ReadAhead(TumFolder(STATIC), depth=2, prepare=prepare) as ahead:
        frames = [ahead.read(5.0) for _ in range(3)]
    for f in frames:
        assert prepared_clip_input(f) is not None
        grid = grid_for(f.height, f.width, 24)
        cells = prepared_frame_geometry(f, memory_pose(f, memory.compat), memory.compat, 0.0, grid)
        assert cells is not None, f"frame {f.index} has no memory geometry"
        want = cell_geometry(f, memory_pose(f, memory.compat), memory.compat, grid)
        np.testing.assert_array_equal(cells.points_mem, want.points_mem)
        np.testing.assert_array_equal(cells.valid, want.valid)
