"""`dynam3d memory inspect` on a saved memory: counts, bounds, PNG; clear error on a damaged file."""

from __future__ import annotations

import json
import math

import numpy as np

from runtime.cli import main
from runtime.memory import Memory, MemoryConfig
from tests.test_memory_support import OracleNetworks, cell_labels, make_frame, onehot_features, pose_looking, room_boxes


def test_inspect_prints_counts_and_draws_png(tmp_path, capsys):
    mem = Memory(OracleNetworks(16), "paper", MemoryConfig(feature_dim=16))
    for i in range(4):
        frame = make_frame(room_boxes(), pose_looking(0.2 * i, 0, 1.0, yaw=math.pi / 2 * i, pitch_down=0.3), i)
        labels = cell_labels(frame)
        mem.update(frame, onehot_features(labels, 16), labels)
    path = mem.save(tmp_path / "map.d3m")
    png = tmp_path / "top.png"
    assert main(["memory", "inspect", str(path), "--png", str(png), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["points"] == mem.store.n_alive and out["instances"] == len(mem.instances)
    assert out["zones"] == len(mem.zones) and out["frames"] == 4
    assert out["bounds_min_m"][0] >= -3.01 and out["bounds_max_m"][0] <= 3.01
    import cv2

    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] > 100
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 5  # points, grid and path are drawn in several colours


def test_inspect_damaged_file_is_one_line_error(tmp_path, capsys):
    bad = tmp_path / "bad.d3m"
    bad.write_bytes(b"D3MEMORY" + b"\x00" * 5)
    assert main(["memory", "inspect", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "truncated" in err and err.count("\n") == 1
