"""The runtime on real frames no one here made: 20 Kinect v1 frames of TUM RGB-D fr1/rpy (tests/data/tum_fr1_rpy,
CC BY 4.0): replay, explore (points, instances, culling as the camera rotates back over the desk), the safety gate
and its local map on real depth with Kinect holes and edges, a dry run and a profile, on the tiny build."""

from __future__ import annotations

import json

import numpy as np
import pytest

from runtime import cli
from runtime.errors import EXIT_OK
from runtime.memory.persist import read_header
from runtime.safety.config import SafetyConfig
from runtime.safety.footprint import Footprint
from runtime.safety.gate import ObstacleGate
from runtime.safety.local_map import LocalObstacleMap
from runtime.sources.tum import TumFolder
from tests.conftest import DATA

TUM = DATA / "tum_fr1_rpy"
# the Kinect as if on a base: 1.0 m up, looking forward (optical z = base x, x = -base y, y = -base z)
T_BASE_CAM = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 1.0], [0, 0, 0, 1]], dtype=float)
BODY = Footprint(length_m=0.612, width_m=0.58, height_m=1.35)


def test_the_fixture_keeps_its_licence_and_calibration():
    readme = (TUM / "README.md").read_text()
    assert "CC BY 4.0" in readme and "Sturm" in readme, "TUM's attribution must stay beside the frames"
    cal = json.loads((TUM / "calibration.json").read_text())
    assert cal["format"] == "dynam3d-calibration/1"
    assert cal["K"] == [[517.3, 0.0, 318.6], [0.0, 516.5, 255.3], [0.0, 0.0, 1.0]]  # TUM fr1 colour (README there)
    assert (cal["width"], cal["height"], cal["tum_depth_units_per_m"]) == (640, 480, 5000)
    assert sum(p.stat().st_size for p in TUM.rglob("*") if p.is_file()) < 15e6, "keep the fixture small"


def test_replay_reads_every_frame_with_its_pose(capsys):
    assert cli.main(["replay", str(TUM), "--world-up", "z"]) == EXIT_OK
    out = capsys.readouterr().out
    lines = [ln for ln in out.splitlines() if " pose" in ln]
    assert len(lines) == 20 and "20 frames from" in out and ", 0 bad" in out
    valid = [float(ln.split("valid_depth=")[1].split()[0]) for ln in lines]
    assert all(0.5 < v < 0.95 for v in valid), f"a Kinect has holes (shadows, glass, range) but mostly depth: {valid}"


@pytest.fixture(scope="module")
def explored(tiny_build, tmp_path_factory):
    """One explore of all 20 frames through the product's memory, per-frame stats kept."""
    from runtime.artifacts.manifest import load_build
    from runtime.artifacts.sessions import SessionFactory
    from runtime.compat import get_compat
    from runtime.memory import Memory, MemoryConfig
    from runtime.memory.onnx_networks import OnnxMemoryNetworks
    from runtime.perception.stage import Perception

    build = load_build(tiny_build)
    profile = get_compat(build.compat)
    sessions = SessionFactory(build)
    mem = Memory(OnnxMemoryNetworks.from_build(build, sessions), profile, MemoryConfig(feature_dim=build.feature_dim))
    stats, cams, far_m = [], [], 0.0
    with TumFolder(TUM) as source, Perception(sessions, profile) as perception:
        for frame in source:
            result = perception(frame)
            stats.append(mem.update(frame, result.patch_features, result.segments))
            cams.append(frame.T_world_cam[:3, 3])
            far_m = max(far_m, float(frame.depth_m.max()))
    return mem, stats, np.array(cams), far_m


def test_explore_puts_real_points_around_the_camera(explored):
    mem, stats, cams, far_m = explored
    points = mem.points_world()
    assert len(points) > 1000 and np.isfinite(points).all()
    # every point lies within the farthest depth measured of where the camera was (the camera barely moves)
    reach = np.linalg.norm(points[:, None, :] - cams[None, :, :], axis=2).min(axis=1)
    assert reach.max() < far_m + 0.2, "points beyond the depth measured: depth units or poses misread"
    assert np.median(reach) < 4.0, "an office: most of what the camera sees is a few metres away"
    assert all(s.inserted > 0 for s in stats)


def test_explore_finds_instances_and_zones(explored):
    mem, _stats, _cams, _far = explored
    s = mem.summary()
    assert s["frames"] == 20
    assert s["instances"] >= 5, "a desk, monitors and a chair make several instances"
    assert s["zones"] >= 1


def test_revisited_views_are_culled_not_piled_up(explored):
    mem, stats, _cams, _far = explored
    inserted = sum(s.inserted for s in stats)
    culled_late = sum(s.culled for s in stats[10:])
    # the camera rolls, pitches and yaws back over the same desk: the later frames replace what they see again
    assert culled_late > 0.5 * sum(s.inserted for s in stats[10:])
    assert len(mem.points_world()) < 0.5 * inserted


def test_explore_command_saves_the_map(tiny_build, tmp_path):
    saved = tmp_path / "tum.d3m"
    assert cli.main(["explore", str(TUM), "--save", str(saved), "--build", str(tiny_build), "--max-frames", "3"]) \
        == EXIT_OK
    summary = read_header(saved)["summary"]
    assert summary["frames"] == 3 and summary["points"] > 0


def test_the_gate_on_real_depth_decides_every_frame():
    gate = ObstacleGate(T_BASE_CAM, BODY, SafetyConfig(stop_distance_m=0.2), step_m=0.25)
    shortened = 0
    with TumFolder(TUM) as source:
        for frame in source:
            holes = frame.depth_m == 0
            assert holes.any(), "a Kinect frame has holes"
            fwd = gate.check_forward(2.0, frame)
            turn = gate.check_turn(np.pi / 2, frame)
            assert 0.0 <= fwd.allowed_m <= 2.0 and 0.0 <= turn.allowed_m <= np.pi / 2
            assert fwd.allowed_m == pytest.approx(round(fwd.allowed_m / 0.25) * 0.25)  # whole steps
            shortened += fwd.shortened
    assert shortened > 0, "the desk in front of the camera stops the forward part in some frames"


def test_holes_do_not_clear_what_the_local_map_saw():
    """A Kinect hole is no depth, not free space: an obstacle seen before stays where a later frame has a hole, and
    is cleared only where the later frame measures depth behind it."""
    with TumFolder(TUM) as source:
        frame = source.frame(0)
    frame.T_world_base = np.eye(4)
    local = LocalObstacleMap(T_BASE_CAM, BODY, SafetyConfig())
    assert local.add(frame) > 0
    before = len(local)
    seen_first = {tuple(p) for p in local.points_world().round(3)}
    seen = frame.depth_m > 0
    holes = np.zeros_like(frame.depth_m)  # the next frame: all holes (the worst Kinect frame: glass, sun, too close)
    local.add(_like(frame, holes, 0.1))
    assert len(local) == before, "holes cleared remembered obstacles"
    behind = np.where(seen, frame.depth_m + 1.0, 0.0).astype(np.float32)  # every seen pixel now 1 m farther
    local.add(_like(frame, behind, 0.2))
    kept = seen_first & {tuple(p) for p in local.points_world().round(3)}
    assert len(kept) < 0.2 * before, "depth measured behind the old obstacles clears them"


def _like(frame, depth_m: np.ndarray, dt_s: float):
    from runtime.frames import Frame

    return Frame(frame.rgb, depth_m, frame.K, frame.stamp_s + dt_s, frame.depth_scale_m,
                 T_world_cam=frame.T_world_cam, T_world_base=np.eye(4))


def test_a_dry_run_on_the_real_frames(tiny_build, tmp_path):
    runs = tmp_path / "runs"
    assert cli.main(["run", "--build", str(tiny_build), "--robot", "scout_mini_d435i", "--source", str(TUM),
                     "--dry-run", "--max-steps", "1", "--runs-dir", str(runs), "--no-record"]) == EXIT_OK
    (run,) = list(runs.iterdir())
    summary = json.loads((run / "summary.json").read_text())
    assert summary["steps"] == 1 and summary["actions"]
    assert summary["world_up"]["aligned"] is False  # TUM fr1's mocap world is z-up to a few degrees (test_world_up)


def test_a_profile_on_the_real_frames(tiny_build, tmp_path):
    prof = tmp_path / "prof"
    assert cli.main(["profile", "--build", str(tiny_build), "--robot", "scout_mini_d435i", "--source", str(TUM),
                     "--steps", "1", "--runs-dir", str(prof), "--no-record"]) == EXIT_OK
    (run,) = list(prof.iterdir())
    stages = json.loads((run / "profile.json").read_text())["stages"]
    for stage in ("frame_read", "segment", "memory_cull"):  # the real frames went through every stage
        assert stages[stage]["p50_ms"] > 0 and stages[stage]["p95_ms"] >= stages[stage]["p50_ms"]
    assert (run / "trace.json").exists()
