"""The rerun view of a memory: points coloured by instance (one colour per instance), a square per live zone, and a
recording that holds those entities."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from runtime.loop.viz import memory_view
from runtime.memory import Memory, MemoryConfig
from tests.test_memory_support import OracleNetworks, cell_labels, make_frame, onehot_features, pose_looking, room_boxes


def _memory() -> tuple[Memory, object]:
    mem = Memory(OracleNetworks(16), "paper", MemoryConfig(feature_dim=16))
    boxes = room_boxes()
    frame = None
    for i, yaw in enumerate((0.0, 0.4)):
        frame = make_frame(boxes, pose_looking(0, 0, 1.0, yaw=yaw), index=i)
        labels = cell_labels(frame)
        mem.update(frame, onehot_features(labels, 16), labels)
    return mem, frame


def test_points_are_coloured_by_instance_and_zones_are_floor_squares() -> None:
    mem, _ = _memory()
    view = memory_view(mem)
    np.testing.assert_array_equal(view.points, mem.points_world())
    assert view.colours_rgb.shape == (len(view.points), 3) and view.colours_rgb.dtype == np.uint8
    owned = view.instance_ids >= 0
    assert len(np.unique(view.instance_ids[owned])) >= 2, "the room has several objects"
    for i in np.unique(view.instance_ids[owned]):  # one colour per instance
        assert len(np.unique(view.colours_rgb[view.instance_ids == i], axis=0)) == 1
    firsts = [view.colours_rgb[np.argmax(view.instance_ids == i)] for i in np.unique(view.instance_ids[owned])]
    assert len(np.unique(np.asarray(firsts), axis=0)) == len(firsts), "different instances, different colours"
    assert len(view.zone_centres) == len(mem.zones) > 0
    assert np.all(view.zone_centres[:, 2] == 0)
    np.testing.assert_allclose(view.zone_half_sizes[:, :2], mem.config.zone_size_m / 2)


def test_rerun_recording_holds_instance_points_and_zone_boxes(tmp_path: Path) -> None:
    pytest.importorskip("rerun", reason="needs the [viz] extra")
    from runtime.loop.viz import RerunViz

    mem, frame = _memory()
    viz = RerunViz(tmp_path / "viz.rrd")
    viz.log_step(0, frame, mem, "stop.")
    viz.close()
    rrd = (tmp_path / "viz.rrd").read_bytes()
    for entity in (b"world/memory/points", b"world/memory/zones", b"world/memory/instances", b"Boxes3D",
                   b"camera/image/rgb", b"decision/now"):
        assert entity in rrd, entity
