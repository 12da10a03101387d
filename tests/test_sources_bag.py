"""ROS 2 bags as a source: bags written by rosbags from sim frames (tests/bag_fixtures.py cites the drivers' docs
for the topics, frame ids, encodings and QoS) read back as the sim's own MCAP of the same frames reads."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import numpy as np
import pytest

from runtime import cli
from runtime.errors import EXIT_ERROR, EXIT_OK, PoseError, RecordingError
from runtime.sources.bag_topics import BagOptions
from runtime.sources.mcap_recording import McapWriter
from runtime.sources.open import open_recording
from tests import bag_fixtures as bf

pytest.importorskip("pybullet", reason="the fixtures are rendered by the sim ([sim] extra)")
N = 5


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """Five sim frames (160x120, known poses), the sim's own MCAP of them and one bag of each kind."""
    from sim.source import SimFrameSource

    src = SimFrameSource("static", width=160, height=120, num_frames=14)
    frames = bf.shifted([src.read() for _ in range(N)])
    root = tmp_path_factory.mktemp("bags")
    own = root / "own.mcap"
    with McapWriter(own, T_base_cam=src.T_base_cam) as w:
        for f in frames:
            w.write_frame(f)
    bags = {kind: bf.write_bag(root / kind, frames, src.T_base_cam, kind)
            for kind in ("aligned", "odometry", "broken_tf", "nan_tf")}
    bags["unaligned"] = bf.write_bag(root / "unaligned", frames, src.T_base_cam, "unaligned", depth_shift_ns=3_000_000)
    bags["sqlite3"] = bf.write_bag(root / "sqlite3", frames, src.T_base_cam, "aligned", storage="sqlite3")
    return {"frames": frames, "own": own, "T_base_cam": src.T_base_cam, **bags}


def _read(path: Path, **options) -> list:
    with open_recording(path, bag=BagOptions(**options)) as source:
        return list(source)


def _memory(frames: list, masks: list):
    from runtime.memory import Memory, MemoryConfig
    from tests import test_memory_support as support

    mem = Memory(support.OracleNetworks(16), "paper", MemoryConfig(feature_dim=16))
    for f, m in zip(frames, masks, strict=True):
        f.instance_mask = m
        labels = support.cell_labels(f)
        mem.update(f, support.onehot_features(labels, 16), labels)
    return mem


def test_aligned_bag_gives_the_same_frames_and_memory_as_the_sims_own_mcap(sim):
    bag, own = _read(sim["aligned"]), _read(sim["own"])
    assert len(bag) == len(own) == N
    for a, b in zip(bag, own, strict=True):
        assert a.stamp_s == b.stamp_s
        assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth_m, b.depth_m)
        assert np.allclose(a.K, b.K) and np.allclose(a.T_world_cam, b.T_world_cam, atol=1e-9)
        assert np.allclose(a.T_world_base, b.T_world_base, atol=1e-9)
    masks = [f.instance_mask for f in sim["frames"]]
    a, b = _memory(bag, masks).state(), _memory(own, masks).state()
    assert a.keys() == b.keys() and a["index.slots"].size > 100  # a real map, not two empty ones
    for k in a:  # the bag's poses went through tf's quaternions: equal to 1e-15, so the map is the same
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        if a[k].dtype.kind == "f":
            np.testing.assert_allclose(a[k], b[k], atol=1e-9, err_msg=k)
        else:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_sqlite3_bag_and_its_bare_db3_and_mcap_file_read_alike(sim):
    (db3,) = sim["sqlite3"].glob("*.db3")
    (mcap,) = sim["aligned"].glob("*.mcap")
    for path in (sim["sqlite3"], db3, mcap):
        frames = _read(path)
        assert [f.stamp_s for f in frames] == [f.stamp_s for f in sim["frames"]]
        assert np.allclose(frames[-1].T_world_cam, sim["frames"][-1].T_world_cam, atol=1e-9)


def test_unaligned_depth_is_registered_to_compressed_colour(sim):
    frames = _read(sim["unaligned"])
    assert len(frames) == N  # depth 3 ms after colour still pairs (bound 20 ms)
    for a, truth in zip(frames, sim["frames"], strict=True):
        assert np.abs(a.rgb.astype(int) - truth.rgb).mean() < 2  # JPEG q95
        both = (a.depth_m > 0) & (truth.depth_m > 0)
        assert both.sum() >= 0.95 * (truth.depth_m > 0).sum()
        assert np.median(np.abs(a.depth_m - truth.depth_m)[both]) < 0.02
        assert np.allclose(a.T_world_cam, truth.T_world_cam, atol=1e-9)


def test_pairs_within_the_bound_only(sim, caplog):
    caplog.set_level(logging.WARNING)
    assert _read(sim["unaligned"], max_pair_dt_s=0.001) == []
    assert "no depth within 1 ms" in caplog.text


def test_odometry_only_bag_places_the_camera_with_the_robot_mount(sim):
    frames = _read(sim["odometry"], T_base_cam=sim["T_base_cam"])
    for a, truth in zip(frames, sim["frames"], strict=True):
        assert np.allclose(a.T_world_cam, truth.T_world_cam, atol=1e-9)
    with pytest.raises(PoseError, match=r"'base_link'.*--robot"):
        _read(sim["odometry"])


def test_broken_tf_tree_names_the_frame_where_the_chain_stops(sim):
    with pytest.raises(PoseError, match=r"stops at 'camera_link'.*no transform with child 'camera_link'"):
        _read(sim["broken_tf"])


def test_wrong_frame_id_is_named(sim):
    with pytest.raises(PoseError, match=r"frame 'camera_colour_optical_frame' is not in the bag's tf tree"):
        _read(sim["aligned"], camera_frame="camera_colour_optical_frame")
    with pytest.raises(PoseError, match=r"--base-frame 'base_footprint' is not on the camera's tf chain"):
        _read(sim["aligned"], base_frame="base_footprint")


def test_a_missing_topic_lists_the_bags_topics(sim):
    with pytest.raises(RecordingError, match=r"--depth-topic /depth: no such topic.*/camera/camera/color/image_raw "
                                             r"\(sensor_msgs/msg/Image\).*/tf_static \(tf2_msgs/msg/TFMessage\)"):
        _read(sim["aligned"], depth_topic="/depth")


def test_frames_before_the_pose_history_are_skipped_not_extrapolated(sim, tmp_path, caplog):
    frames = sim["frames"]
    caplog.set_level(logging.WARNING)
    early = bf.write_bag(tmp_path / "early", frames, sim["T_base_cam"], "aligned", pose_from=1)
    got = _read(early)
    assert [f.stamp_s for f in got] == [f.stamp_s for f in frames[1:]]
    assert "never extrapolated" in caplog.text


def test_record_and_export_tum_from_a_bag(sim, tmp_path):
    out = tmp_path / "r.mcap"
    assert cli.main(["record", "--source", str(sim["aligned"]), "--out", str(out)]) == EXIT_OK
    again = _read(out)
    assert [f.stamp_s for f in again] == [f.stamp_s for f in sim["frames"]]
    assert np.allclose(again[2].T_world_cam, sim["frames"][2].T_world_cam, atol=1e-9)
    tum = tmp_path / "tum"
    assert cli.main(["export-tum", str(sim["unaligned"]), "--out", str(tum)]) == EXIT_OK
    assert len((tum / "rgb.txt").read_text().split("\n")) >= N


# bad input: each a clear error naming the topic and the message index, and nothing written

def _refused(tmp_path: Path, bag: Path, capsys, *extra: str) -> str:
    out = tmp_path / "out.mcap"
    assert cli.main(["record", "--source", str(bag), "--out", str(out), *extra]) == EXIT_ERROR
    assert not out.exists()
    return capsys.readouterr().err


def test_truncated_bag(sim, tmp_path, capsys):
    bag = tmp_path / "cut"
    shutil.copytree(sim["aligned"], bag)
    (f,) = bag.glob("*.mcap")
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    before = sorted(p.stat().st_mtime_ns for p in bag.iterdir())
    err = _refused(tmp_path, bag, capsys)
    assert "cut" in err and "aligned.mcap" in err
    assert sorted(p.stat().st_mtime_ns for p in bag.iterdir()) == before
    (db3,) = shutil.copytree(sim["sqlite3"], tmp_path / "cutdb").glob("*.db3")
    db3.write_bytes(db3.read_bytes()[:4096])
    assert "sqlite3.db3" in _refused(tmp_path, db3.parent, capsys)


def test_metadata_that_disagrees_with_its_files(sim, tmp_path, capsys):
    bag = shutil.copytree(sim["aligned"], tmp_path / "meta")
    meta = bag / "metadata.yaml"
    meta.write_text(meta.read_text().replace(f"message_count: {N}", f"message_count: {N + 3}", 1))
    assert "messages, the bag's files hold" in _refused(tmp_path, bag, capsys)
    meta.write_text(meta.read_text().replace("aligned.mcap", "other.mcap"))
    assert "lists other.mcap, which is not in the folder" in _refused(tmp_path, bag, capsys)


def _bag_with_colour(tmp_path: Path, sim, **image) -> Path:
    """The aligned bag with colour message 1 replaced by an Image built from `image`'s fields."""
    path = tmp_path / "odd"
    w = bf.BagWriter(path)
    frames, T = sim["frames"], sim["T_base_cam"]
    bf.write_static_and_odom(w, frames, T)
    for i, f in enumerate(frames):
        ns = int(round(f.stamp_s * 1e9))
        msg = w.image(ns, bf.COLOUR_FRAME, f.rgb, "rgb8")
        if i == 1:
            for key, value in image.items():
                setattr(msg, key, value)
        w.put(f"{bf.NS}/color/camera_info", w.info(ns, bf.COLOUR_FRAME, f.K, f.width, f.height), ns)
        w.put(f"{bf.NS}/color/image_raw", msg, ns)
        w.put(f"{bf.NS}/aligned_depth_to_color/image_raw",
              w.image(ns, bf.COLOUR_FRAME, np.rint(f.depth_m * 1000).astype(np.uint16), "16UC1"), ns)
    w.close()
    return path


def test_bgr8_colour_and_32fc1_depth_in_metres(sim, tmp_path):
    """Encodings other drivers use (ZED: bgra/32FC1 m; OpenCV pipelines: bgr8): read to the same frame."""
    path = tmp_path / "bgr"
    w = bf.BagWriter(path)
    frames = sim["frames"]
    bf.write_static_and_odom(w, frames, sim["T_base_cam"])
    for f in frames:
        ns = int(round(f.stamp_s * 1e9))
        depth_m = np.where(f.depth_m > 0, f.depth_m, np.nan).astype(np.float32)  # NaN = no depth, as ZED writes it
        w.put(f"{bf.NS}/color/camera_info", w.info(ns, bf.COLOUR_FRAME, f.K, f.width, f.height), ns)
        w.put(f"{bf.NS}/color/image_raw", w.image(ns, bf.COLOUR_FRAME, f.rgb[:, :, ::-1], "bgr8"), ns)
        w.put(f"{bf.NS}/aligned_depth_to_color/image_raw", w.image(ns, bf.COLOUR_FRAME, depth_m, "32FC1"), ns)
    w.close()
    for a, truth in zip(_read(path), frames, strict=True):
        assert np.array_equal(a.rgb, truth.rgb)
        assert np.array_equal(a.depth_m > 0, truth.depth_m > 0)
        assert np.abs(a.depth_m - truth.depth_m).max() <= 0.0005 + 1e-6  # stored as mm


def test_unknown_encoding(sim, tmp_path, capsys):
    err = _refused(tmp_path, _bag_with_colour(tmp_path, sim, encoding="yuv422"), capsys)
    assert "/camera/camera/color/image_raw message 1: colour encoding 'yuv422' is not supported" in err


def test_image_whose_step_or_size_disagrees_with_its_data(sim, tmp_path, capsys):
    err = _refused(tmp_path, _bag_with_colour(tmp_path, sim, step=160 * 3 + 4), capsys)
    assert "/camera/camera/color/image_raw message 1:" in err and "data bytes, but step 484" in err
    shutil.rmtree(tmp_path / "odd")
    err = _refused(tmp_path, _bag_with_colour(tmp_path, sim, step=100), capsys)
    assert "message 1: step 100 is shorter than a row" in err


def test_non_finite_pose(sim, tmp_path, capsys):
    err = _refused(tmp_path, sim["nan_tf"], capsys)
    assert "/tf message 2 transform 0 (odom -> base_link): translation [nan, nan, nan] is not finite" in err


def test_dry_run_on_a_bag_writes_a_recording_ros_tools_read(sim, tiny_build, tmp_path):
    """The run's recording.mcap read with rosbags (not our decoder): the tf tree, the memory cloud and markers, the
    actions; its JSON channels are schemaless, so rosbags opens the file."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    runs = tmp_path / "runs"
    assert cli.main(["run", "--build", str(tiny_build), "--source", str(sim["aligned"]), "--robot", "sim",
                     "--dry-run", "--max-steps", "3", "--runs-dir", str(runs)]) == EXIT_OK
    (run,) = list(runs.iterdir())
    steps = json.loads((run / "summary.json").read_text())["steps"]
    assert steps >= 1
    ts = get_typestore(Stores.ROS2_HUMBLE)
    got: dict[str, list] = {}
    with AnyReader([run / "recording.mcap"], default_typestore=ts) as reader:
        ros = [c for c in reader.connections if c.msgtype != "__schemaless__"]
        assert {c.topic for c in reader.connections} - {c.topic for c in ros} >= {"/dynam3d/step"}
        for conn, _, raw in reader.messages(connections=ros):
            got.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    (static,) = got["/tf_static"]
    mount = static.transforms[0]
    assert (mount.header.frame_id, mount.child_frame_id) == ("base_link", "camera_color_optical_frame")
    assert np.isclose(mount.transform.translation.z, sim["T_base_cam"][2, 3])
    assert len(got["/tf"]) == steps and all(m.transforms[0].child_frame_id == "base_link" for m in got["/tf"])
    x = got["/tf"][-1].transforms[0].transform.translation.x
    assert np.isclose(x, sim["frames"][steps - 1].T_world_base[0, 3])
    assert all(m.data for m in got["/dynam3d/action"]) and len(got["/dynam3d/action"]) == steps
    (cloud,) = got["/dynam3d/memory/points"]  # step 0 only: the memory is written every 10 steps
    assert cloud.header.frame_id == "odom" and [f.name for f in cloud.fields] == ["x", "y", "z", "rgb", "instance"]
    assert cloud.width > 100 and cloud.data.size == cloud.width * cloud.point_step
    xyz = cloud.data.view(np.float32).reshape(cloud.width, -1)[:, :3]
    assert np.isfinite(xyz).all()
    (markers,) = got["/dynam3d/memory/markers"]
    assert markers.markers[0].action == 3 and {m.ns for m in markers.markers[1:]} <= {"instances", "zones"}
    assert again_frames(run / "recording.mcap") == steps  # and our own reader still reads its frames


def again_frames(path: Path) -> int:
    with open_recording(path) as source:
        return sum(1 for _ in source)
