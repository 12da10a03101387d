"""Issue 18: memory quality against ground truth (`runtime.memory.evaluation`), `dynam3d memory eval` and
`dynam3d explore --masks gt`, on the box world and on the recorded sim fixtures."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from runtime.cli import main
from runtime.memory import Memory, MemoryConfig
from runtime.memory.evaluation import ChangeTracker, SceneChange, SceneTruth, light_state, quality
from sim.scenarios import scene_truth
from tests.test_memory_support import Box, OracleNetworks, cell_labels, make_frame, onehot_features, pose_looking

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data"
D = 32
FLOOR = [Box(9, (-4, -4, -0.1), (4, 4, 0)), Box(8, (4, -4, 0), (4.1, 4, 2.5))]  # floor and a wall: background
OBJECTS = [Box(11, (1.5, -0.3, 0), (2.0, 0.2, 0.6)), Box(12, (1.6, 0.8, 0), (2.1, 1.3, 0.5))]


def truth_of(boxes: list[Box], changes=()) -> SceneTruth:
    return SceneTruth({b.gid: (np.array(b.lo), np.array(b.hi)) for b in boxes}, list(changes))


def feed(mem: Memory, boxes: list[Box], poses: list[np.ndarray], frames: list, tracker=None) -> None:
    for T in poses:
        f = make_frame(boxes, T, len(frames))
        labels = cell_labels(f)  # floor (9) and wall (8) are segments, as a segmenter would give them
        f.instance_mask = np.where(f.instance_mask >= 11, f.instance_mask, 0)  # ... and background (0) in the GT
        mem.update(f, onehot_features(labels, D), labels)
        frames.append(f)
        if tracker is not None:
            tracker.after_update(len(frames) - 1, f, light_state(mem))


def look(i: int) -> np.ndarray:
    return pose_looking(0, 0, 1.0, yaw=math.radians(-10 + 10 * i), pitch_down=0.5)


def test_quality_of_a_clean_static_memory():
    mem, frames = Memory(OracleNetworks(D), "paper", MemoryConfig(feature_dim=D)), []
    feed(mem, [*FLOOR, *OBJECTS], [look(i) for i in range(3)], frames)
    q = quality(light_state(mem), frames, truth_of(OBJECTS))
    assert q["objects"] == 2 and q["coverage"] == 1.0 and q["instances_per_object"] == 1.0
    assert q["purity_weighted"] > 0.95  # points of each instance lie in its object's box
    assert 0.3 < q["background_share"] < 0.95 and q["flagged_background_share"] > 0.3
    without_boxes = quality(light_state(mem), frames)
    assert without_boxes["labels_from"] == "masks" and without_boxes["purity_weighted"] == 1.0


def test_removed_object_points_are_counted_until_its_place_is_seen_again():
    gone, kept = OBJECTS
    change = SceneChange(3, "remove", gone.gid, gone.lo, gone.hi)
    tracker = ChangeTracker(truth_of([kept], [change]))
    mem, frames = Memory(OracleNetworks(D), "paper", MemoryConfig(feature_dim=D)), []
    feed(mem, [*FLOOR, *OBJECTS], [look(i) for i in range(3)], frames, tracker)
    away = pose_looking(0, 0, 1.0, yaw=math.pi, pitch_down=0.5)
    feed(mem, [*FLOOR, kept], [away, look(1)], frames, tracker)  # frame 3: away (place unseen), frame 4: revisit
    rep = tracker.report(light_state(mem), frames)
    hist = tracker.history[gone.gid]
    assert hist[0] > 20, "the object's points are stored before the revisit"
    assert rep["removed"][str(gone.gid)]["revisited"] and rep["removed_points_after_revisit"] == 0


def test_scene_truth_json_is_read_and_bad_entries_name_the_file():
    t = SceneTruth.from_json(scene_truth(0, "dynamic", 40), "x.json")
    assert {c.action for c in t.changes} == {"remove", "move"} and len(t.boxes) >= 8
    with pytest.raises(Exception, match="y.json: change 'move' of object 3"):
        SceneTruth.from_json({"objects": [], "changes": [{"frame": 1, "action": "move", "object_id": 3,
                                                          "old_lo": [0, 0, 0], "old_hi": [1, 1, 1]}]}, "y.json")


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "runtime.cli", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=600)


def test_memory_eval_with_a_build_on_the_dynamic_fixture(tiny_build, tmp_path):
    objects = tmp_path / "objects.json"
    objects.write_text(json.dumps(scene_truth(0, "dynamic", 40)))
    out, png = tmp_path / "eval.json", tmp_path / "top.png"
    res = _cli("memory", "eval", str(DATA / "dynamic"), "--build", str(tiny_build), "--masks", "gt", "--objects",
               str(objects), "--out", str(out), "--png", str(png))
    assert res.returncode == 0, res.stderr
    assert "compat profile: paper (the build's default for random-init weights)" in res.stdout
    rep = json.loads(out.read_text())
    assert rep["profile"] == "paper" and rep["frames"] == 40 and rep["labels_from"] == "boxes"
    for key in ("purity_weighted", "coverage", "instances_per_object", "background_share"):
        assert rep[key] is not None and 0 <= rep[key] <= 10
    assert rep["removed_points_after_revisit"] == 0 and rep["new_place_instance_found"] is True
    import cv2

    img = cv2.imread(str(png))
    assert img is not None and len(np.unique(img.reshape(-1, 3), axis=0)) > 5


def test_explore_with_gt_masks_then_eval_the_saved_memory(tiny_build, tmp_path, capsys):
    path = tmp_path / "map.d3m"
    assert main(["explore", str(DATA / "static"), "--build", str(tiny_build), "--masks", "gt", "--save",
                 str(path), "--max-frames", "12"]) == 0
    assert "compat profile: paper" in capsys.readouterr().out
    assert main(["memory", "inspect", str(path), "--json"]) == 0
    inspected = json.loads(capsys.readouterr().out)
    assert 0 < inspected["background_share"] < 1
    assert main(["memory", "eval", str(DATA / "static"), "--memory", str(path), "--max-frames", "12", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    # GT segments: impurity comes only from the (random) discriminator merging two objects' segments
    assert rep["labels_from"] == "masks" and 0.9 <= rep["purity_weighted"] <= 1.0
    assert rep["points"] == inspected["points"]
    # another stride than the memory was built with: refused, naming the option
    assert main(["memory", "eval", str(DATA / "static"), "--memory", str(path), "--max-frames", "12",
                 "--stride", "2"]) == 1
    assert "--stride" in capsys.readouterr().err


def test_gt_masks_without_masks_is_a_clear_error_and_writes_nothing(tiny_build, tmp_path, capsys):
    rec = tmp_path / "nomask"
    shutil.copytree(DATA / "static", rec)
    (rec / "mask.txt").unlink()
    path = tmp_path / "map.d3m"
    assert main(["explore", str(rec), "--build", str(tiny_build), "--masks", "gt", "--save", str(path),
                 "--max-frames", "2"]) == 1
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]
    assert "no instance mask" in last and "--masks gt" in last and "Traceback" not in err
    assert not path.exists()
    out = tmp_path / "eval.json"
    assert main(["memory", "eval", str(rec), "--build", str(tiny_build), "--out", str(out)]) == 1
    assert "no instance mask" in capsys.readouterr().err and not out.exists()


def test_memory_eval_needs_exactly_one_of_memory_or_build(tmp_path, capsys):
    out = tmp_path / "eval.json"
    assert main(["memory", "eval", str(DATA / "static"), "--out", str(out)]) == 1
    assert "exactly one of --memory" in capsys.readouterr().err and not out.exists()
    bad = tmp_path / "objects.json"
    bad.write_text("{not json")
    assert main(["memory", "eval", str(DATA / "static"), "--memory", str(tmp_path / "m.d3m"), "--objects",
                 str(bad), "--out", str(out)]) == 1
    assert f"--objects {bad}" in capsys.readouterr().err and not out.exists()
