"""`--world-up`: a recording's up is estimated at start; a world that is not z-up is aligned (auto) or refused, and a
z-up one is left alone. Real frames: the TUM fixture as recorded and with its trajectory tilted 30 degrees (what a
SLAM tool's or another mocap's pose file looks like); the sim fixture for a z-up world."""

from __future__ import annotations

import math

import numpy as np
import pytest

from runtime import cli
from runtime.errors import EXIT_ERROR, EXIT_OK, EndOfStream, FrameError, PoseError
from runtime.frames import Frame
from runtime.memory.background import structure_mask
from runtime.poses.pose_file import PoseFileOptions
from runtime.poses.poses import format_pose_line, read_pose_file
from runtime.poses.world_up import WorldUpAlign, estimate_up, rotation_to_z
from runtime.sources.open import open_recording
from runtime.sources.source import FrameSource
from runtime.sources.tum import TumFolder
from tests.conftest import DATA

TUM = DATA / "tum_fr1_rpy"
TILT_DEG = 30.0


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


@pytest.fixture(scope="module")
def tilted(tmp_path_factory):
    """TUM's trajectory with its world turned TILT_DEG about a horizontal axis, as a `--poses` file."""
    axis = np.array([math.cos(0.7), math.sin(0.7), 0.0])
    c, s = math.cos(math.radians(TILT_DEG)), math.sin(math.radians(TILT_DEG))
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + s * K + (1 - c) * K @ K
    path = tmp_path_factory.mktemp("tilted") / "tilted.txt"
    path.write_text("".join(format_pose_line(t, T @ P) + "\n" for t, P in read_pose_file(TUM / "groundtruth.txt")))
    return path


@pytest.mark.parametrize("up", [[0, 0, 1], [0.3, -0.2, 0.9], [1, 0, 0], [0, 0.001, -1], [0, 0, -1]])
def test_rotation_to_z_is_a_rotation_about_the_horizontal(up):
    up = np.array(up, float) / np.linalg.norm(up)
    R = rotation_to_z(up)[:3, :3]
    assert np.allclose(R @ up, [0, 0, 1], atol=1e-9)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-9) and np.linalg.det(R) == pytest.approx(1.0)
    assert abs(R[2, 2] - up[2]) < 1e-9 or up[2] < -0.999  # the smallest rotation: tilt = angle(up, z)


def test_tum_fr1_is_z_up_though_its_camera_looks_down():
    with TumFolder(TUM) as source:
        frames = [source.read() for _ in range(10)]
    est = estimate_up(frames)
    assert est.method == "plane" and est.tilt_deg < 5.0, est.as_dict()
    camera_up = np.mean([f.T_world_cam[:3, :3] @ [0, -1, 0] for f in frames], axis=0)
    assert _angle_deg(camera_up, np.array([0, 0, 1.0])) > 30, "the hand-held Kinect is pitched down at the desk"


def test_a_z_up_world_is_left_untouched():
    with open_recording(TUM, world_up="auto") as auto, open_recording(TUM, world_up="z") as raw:
        assert not auto.aligned
        for _ in range(12):  # past the frames read ahead
            assert np.array_equal(auto.read().T_world_cam, raw.read().T_world_cam)
    with open_recording(DATA / "static", world_up="auto") as sim:  # the sim's odometry: z-up by construction
        assert sim.estimate.method == "base" and sim.estimate.tilt_deg < 1e-6 and not sim.aligned
    # the sim's camera poses alone (no base pose): its camera is pitched 14 deg down, the mounting and floor say up
    with open_recording(DATA / "static", poses=PoseFileOptions(DATA / "static" / "groundtruth.txt"),
                        world_up="auto") as cam_only:
        assert cam_only.estimate.method == "plane" and cam_only.estimate.tilt_deg < 3 and not cam_only.aligned


def test_a_tilted_world_is_detected_and_refused_naming_the_flag(tilted):
    with pytest.raises(PoseError) as exc:
        open_recording(TUM, poses=PoseFileOptions(tilted), world_up="refuse")
    message = str(exc.value)
    assert "deg from +z" in message and "--world-up auto" in message and "--world-up z" in message


def test_explore_refused_writes_nothing(tilted, tiny_build, tmp_path, capsys):
    saved = tmp_path / "map.d3m"
    assert cli.main(["explore", str(TUM), "--poses", str(tilted), "--world-up", "refuse", "--save", str(saved),
                     "--build", str(tiny_build)]) == EXIT_ERROR
    assert "--world-up auto" in capsys.readouterr().err
    assert not saved.exists()


def _structure_share(frames: list[Frame]) -> tuple[float, float]:
    """(share of depth points the structure test calls floor/wall/ceiling, camera height over the lowest 1%)."""
    shares, heights = [], []
    for f in frames:
        d = f.depth_m[::8, ::8]
        v, u = np.nonzero(d > 0)
        z = d[v, u]
        pc = np.stack([(u * 8 - f.K[0, 2]) / f.K[0, 0] * z, (v * 8 - f.K[1, 2]) / f.K[1, 1] * z, z])
        pw = (f.T_world_cam[:3, :3] @ pc).T + f.T_world_cam[:3, 3]
        floor_z = np.percentile(pw[:, 2], 1)
        shares.append(structure_mask(pw, f.T_world_cam[2, 3], floor_z).mean())
        heights.append(f.T_world_cam[2, 3] - floor_z)
    return float(np.mean(shares)), float(np.median(heights))


def test_a_tilted_world_is_aligned_and_the_floor_is_below_the_camera(tilted):
    with open_recording(TUM, world_up="z") as raw:
        original = list(raw)
    with open_recording(TUM, poses=PoseFileOptions(tilted), world_up="z") as trusted:
        unaligned = list(trusted)
    with open_recording(TUM, poses=PoseFileOptions(tilted), world_up="auto") as auto:
        assert auto.aligned and abs(auto.estimate.tilt_deg - TILT_DEG) < 5.0
        summary = auto.summary()
        aligned = list(auto)
    assert summary["mode"] == "auto" and summary["aligned"] and len(summary["T_aligned_world"]) == 4
    assert len(aligned) == len(original) == 20
    for a, o in zip(aligned, original, strict=True):  # the alignment undoes the tilt (to TUM's own few degrees)
        assert _angle_deg(a.T_world_cam[:3, 2], o.T_world_cam[:3, 2]) < 5.0
    share_o, height_o = _structure_share(original)
    share_u, height_u = _structure_share(unaligned)
    share_a, height_a = _structure_share(aligned)
    # aligned: floor/desk/walls are found as in the z-up original, the floor ~1.3-1.6 m under the hand-held Kinect
    assert share_a > 0.8 * share_o and share_a > 1.5 * share_u, (share_o, share_u, share_a)
    assert 1.0 < height_a < 2.0 and abs(height_a - height_o) < 0.2


def test_gravity_from_an_accelerometer_wins():
    up = np.array([0.0, math.sin(0.5), math.cos(0.5)])  # the world's up is 28.6 deg off z
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # a camera looking along +y, its -y = world z
    frames = [Frame(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.float32), np.diag([2.0, 2.0, 1.0]), float(i),
                    0.001, T_world_cam=T, extras={"accel_cam": T[:3, :3].T @ up * 9.81}) for i in range(3)]
    est = estimate_up(frames)
    assert est.method == "gravity" and np.allclose(est.up_world, up) and est.tilt_deg == pytest.approx(28.65, 0.01)


class _Listed(FrameSource):
    def __init__(self, items: list) -> None:
        self.items, self.reads = list(items), 0

    def read(self, timeout_s: float = 1.0) -> Frame:
        self.reads += 1
        if not self.items:
            raise EndOfStream("end")
        item = self.items.pop(0)
        if isinstance(item, BaseException):
            raise item
        return item


def test_the_read_ahead_hands_bad_frames_and_the_end_on_in_order():
    with TumFolder(TUM) as tum:
        good = [tum.frame(i) for i in range(3)]
    listed = _Listed([good[0], FrameError("bad depth"), good[1], good[2]])
    source = WorldUpAlign(listed, "auto", window=10)
    assert source.read().index == 0
    with pytest.raises(FrameError, match="bad depth"):
        source.read()
    assert [source.read().index for _ in range(2)] == [1, 2]
    for _ in range(2):
        with pytest.raises(EndOfStream):
            source.read()
    trusted = _Listed(good)
    WorldUpAlign(trusted, "z")
    assert trusted.reads == 0, "--world-up z reads nothing ahead"
    with pytest.raises(PoseError, match="--world-up must be one of"):
        WorldUpAlign(_Listed(good), "up")


def test_the_flag_is_a_usage_error_when_misspelt(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["replay", str(TUM), "--world-up", "y"])
    assert exc.value.code == 2 and "--world-up" in capsys.readouterr().err


def test_replay_and_run_record_the_alignment(tilted, tiny_build, tmp_path, capsys):
    assert cli.main(["replay", str(TUM), "--poses", str(tilted), "--max-frames", "2"]) == EXIT_OK
    assert "deg from +z" in capsys.readouterr().err
    runs = tmp_path / "runs"
    assert cli.main(["run", "--build", str(tiny_build), "--robot", "scout_mini_d435i", "--source", str(TUM),
                     "--poses", str(tilted), "--dry-run", "--max-steps", "1", "--runs-dir", str(runs),
                     "--no-record"]) == EXIT_OK
    import json

    (run,) = list(runs.iterdir())
    up = json.loads((run / "summary.json").read_text())["world_up"]
    assert up["aligned"] and up["estimate"]["method"] == "plane" and abs(up["estimate"]["tilt_deg"] - TILT_DEG) < 5


def _zone_layers(tiny_build, source) -> set[float]:
    """Heights (cell centres, m) of the zone cells an explore of every 2nd frame of `source` makes."""
    from runtime.artifacts.manifest import load_build
    from runtime.artifacts.sessions import SessionFactory
    from runtime.compat import get_compat
    from runtime.memory import Memory, MemoryConfig
    from runtime.memory.onnx_networks import OnnxMemoryNetworks
    from runtime.memory.zones import cell_centres
    from runtime.perception.stage import Perception

    build = load_build(tiny_build)
    profile = get_compat(build.compat)
    sessions = SessionFactory(build)
    mem = Memory(OnnxMemoryNetworks.from_build(build, sessions), profile, MemoryConfig(feature_dim=build.feature_dim))
    with source, Perception(sessions, profile) as perception:
        for i, frame in enumerate(source):
            if i % 2 == 0:
                result = perception(frame)
                mem.update(frame, result.patch_features, result.segments)
    centres = cell_centres(np.array(sorted(mem.zone_of_cell), np.int64), mem.config.zone_size_m)
    return {round(float(z), 2) for z in centres[:, 2]}


def test_the_zones_lie_on_the_aligned_floor(tilted, tiny_build):
    """An office 0-2 m high fills one layer of 2 m zone cells when z is up; tilted 30 deg, it spills into another."""
    options = PoseFileOptions(tilted)
    assert len(_zone_layers(tiny_build, open_recording(TUM, poses=options, world_up="z"))) > 1
    assert len(_zone_layers(tiny_build, open_recording(TUM, poses=options, world_up="auto"))) == 1
