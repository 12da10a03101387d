"""TUM and MCAP writers/readers round trip bit-exactly; bad input gives project errors naming the file."""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from runtime.errors import EndOfStream, FrameError, FrameTimeout, PoseError, RecordingError
from runtime.frames.calibration import Calibration
from runtime.frames.frame import Frame
from runtime.sources.background import BackgroundReader
from runtime.sources.mcap_recording import DEPTH_TOPIC, McapRecording, McapWriter
from runtime.sources.tum import TumFolder, TumWriter

H, W = 24, 32
K = np.array([[30.0, 0, 16], [0, 30.0, 12], [0, 0, 1]])


def _pose(yaw: float, x: float) -> np.ndarray:
    T = np.eye(4)
    T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    T[0, 3] = x
    return T


def _frames(n: int = 5, seed: int = 0) -> list[Frame]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        raw = rng.integers(0, 12000, (H, W)).astype(np.uint16)
        out.append(Frame(
            rgb=rng.integers(0, 256, (H, W, 3), dtype=np.uint8), depth_m=raw / 1000.0, K=K, stamp_s=100.0 + i / 30,
            depth_scale_m=0.001, T_world_cam=_pose(0.3 * i, 0.1 * i), index=i, source="test",
            instance_mask=rng.integers(0, 40000, (H, W)).astype(np.uint16), T_world_base=_pose(0.3 * i, 0),
        ))
    return out


def _tum(tmp_path: Path, frames: list[Frame]) -> Path:
    root = tmp_path / "tum"
    with TumWriter(root, Calibration(width=W, height=H, K=K, depth_scale_m=0.001, T_base_cam=_pose(0, 0.2))) as w:
        for f in frames:
            w.write(f)
    return root


def _same(a: Frame, b: Frame, exact_stamp: bool = True) -> None:
    assert np.array_equal(a.rgb, b.rgb)
    assert np.array_equal(a.depth_m, b.depth_m) and a.depth_m.dtype == b.depth_m.dtype == np.float32
    assert np.array_equal(a.instance_mask, b.instance_mask)
    assert a.stamp_s == b.stamp_s if exact_stamp else abs(a.stamp_s - b.stamp_s) <= 1e-9  # files keep ns
    assert np.array_equal(a.K, b.K)


def test_mcap_round_trip_and_json_topic(tmp_path: Path) -> None:
    frames = _frames()
    path = tmp_path / "x.mcap"
    with McapWriter(path, T_base_cam=_pose(0, 0.2), fps=30.0) as w:
        for f in frames:
            w.write_frame(f)
        w.write_json("/base/command", 100.05, {"action": "forward", "distance_m": 0.25})
    got = list(McapRecording(path))
    assert len(got) == len(frames)
    for a, b in zip(got, frames):
        _same(a, b, exact_stamp=False)
        assert np.allclose(a.T_world_cam, b.T_world_cam, atol=1e-12)
        assert np.allclose(a.T_world_base, b.T_world_base, atol=1e-12)
    assert [(t, s, r) for t, s, r in McapRecording(path).iter_json("/base/command")] == [
        ("/base/command", 100.05, {"action": "forward", "distance_m": 0.25})]
    # a generic reader sees zstd chunks and the ros2 profile
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        assert {c.compression for c in reader.get_summary().chunk_indexes} == {"zstd"}
        schemas = {s.name for s in reader.get_summary().schemas.values()}
    assert {"sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo", "geometry_msgs/msg/PoseStamped"} <= schemas


def test_mcap_to_tum_is_bit_exact(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    with McapWriter(path) as w:
        for f in _frames():
            w.write_frame(f)
    from_mcap = list(McapRecording(path))
    from_tum = list(TumFolder(_tum(tmp_path, from_mcap)))
    for a, b in zip(from_tum, from_mcap, strict=True):
        _same(a, b)
        assert np.array_equal(a.T_world_cam, b.T_world_cam)
        assert np.array_equal(a.T_world_base, b.T_world_base)


def test_tum_layout_is_plain_tum(tmp_path: Path) -> None:
    root = _tum(tmp_path, _frames(3))
    cal = json.loads((root / "calibration.json").read_text())
    assert cal["tum_depth_units_per_m"] == 5000 and cal["depth_scale_m"] == 0.001
    line = [x for x in (root / "depth.txt").read_text().splitlines() if not x.startswith("#")][0]
    stamp, rel = line.split()
    assert float(stamp) == pytest.approx(100.0) and rel.startswith("depth/")
    im = Image.open(root / rel)
    assert im.mode == "I;16"
    # 5000 units per metre: a raw D435 value of d mm is stored as 5 d
    assert np.array_equal(np.asarray(im), (np.rint(_frames(1)[0].depth_m.astype(np.float64) * 5000)).astype(np.uint16))
    gt = [x.split() for x in (root / "groundtruth.txt").read_text().splitlines() if not x.startswith("#")]
    assert len(gt) == 3 and all(len(x) == 8 for x in gt)
    # frame 1 turned 0.3 rad about z: qz = sin(0.15), qw = cos(0.15)
    assert float(gt[1][6]) == pytest.approx(math.sin(0.15)) and float(gt[1][7]) == pytest.approx(math.cos(0.15))


def test_truncated_png(tmp_path: Path) -> None:
    root = _tum(tmp_path, _frames(3))
    victim = sorted((root / "rgb").iterdir())[1]
    victim.write_bytes(victim.read_bytes()[:200])
    src = TumFolder(root)
    src.read()
    with pytest.raises(FrameError, match=rf"{victim.name}: cannot decode the PNG .*truncated"):
        src.read()
    assert src.read().index == 2  # the loop can go on past the bad frame


def test_missing_calibration(tmp_path: Path) -> None:
    root = _tum(tmp_path, _frames(2))
    (root / "calibration.json").unlink()
    with pytest.raises(RecordingError, match=r"calibration\.json is missing.*export-tum"):
        TumFolder(root)


def test_depth_of_the_wrong_size(tmp_path: Path) -> None:
    root = _tum(tmp_path, _frames(2))
    victim = sorted((root / "depth").iterdir())[0]
    Image.fromarray(np.zeros((H // 2, W // 2), np.uint16)).save(victim)
    with pytest.raises(FrameError, match=rf"{victim.name}: depth is 16x12 but colour is 32x24.*aligned"):
        TumFolder(root).read()


def test_all_zero_depth_frame(tmp_path: Path) -> None:
    root = _tum(tmp_path, _frames(2))
    victim = sorted((root / "depth").iterdir())[0]
    Image.fromarray(np.zeros((H, W), np.uint16)).save(victim)
    src = TumFolder(root, min_valid_depth=0.01)
    with pytest.raises(FrameError, match=rf"{victim.name}: only 0.0% of depth pixels are valid"):
        src.read()
    assert src.read().index == 1


def test_nan_depth_frame_in_mcap(tmp_path: Path) -> None:
    """A 32FC1 depth topic (metres, as many ROS drivers publish) that is all NaN."""
    from runtime.sources import ros2_msgs

    path = tmp_path / "nan.mcap"
    f = _frames(1)[0]
    with McapWriter(path) as w:
        w.write_frame(f)
    # rewrite the depth message of the same stamp as an all-NaN float image
    from mcap.reader import make_reader
    from mcap.writer import Writer

    out = tmp_path / "nan2.mcap"
    with open(path, "rb") as fin, open(out, "wb") as fout:
        reader = make_reader(fin)
        w = Writer(fout)
        w.start(profile="ros2")
        ids: dict = {}
        for schema, channel, msg in reader.iter_messages():
            if channel.topic not in ids:
                sid = w.register_schema(schema.name, schema.encoding, schema.data) if schema else 0
                ids[channel.topic] = w.register_channel(channel.topic, channel.message_encoding, sid)
            data = msg.data
            if channel.topic == DEPTH_TOPIC:
                data = ros2_msgs.encode_image(msg.log_time, "cam", np.full((H, W), np.nan, np.float32), "32FC1")
            w.add_message(ids[channel.topic], msg.log_time, data, msg.log_time)
        w.finish()
    src = McapRecording(out, min_valid_depth=0.01)
    with pytest.raises(FrameError, match=rf"nan2\.mcap t=\d+ ns {DEPTH_TOPIC}: frame 0 has only 0.0% valid depth"):
        src.read()
    with pytest.raises(EndOfStream):
        src.read()
    frame = McapRecording(out).read()  # without the check NaN reads as 0 = invalid
    assert frame.valid_depth_fraction == 0.0


def test_pose_file_with_fewer_entries_than_frames(tmp_path: Path) -> None:
    root = _tum(tmp_path, _frames(5))
    gt = root / "groundtruth.txt"
    lines = gt.read_text().splitlines()
    gt.write_text("\n".join(lines[:-2]) + "\n")  # 3 poses for 5 frames
    with pytest.raises(PoseError, match=r"groundtruth\.txt: 3 poses for 5 frames; frame 3 .* 1 more"):
        TumFolder(root)


def test_not_an_mcap_file(tmp_path: Path) -> None:
    bogus = tmp_path / "x.mcap"
    bogus.write_bytes(b"PK\x03\x04 not a recording")
    with pytest.raises(RecordingError, match=r"x\.mcap: not an MCAP file"):
        McapRecording(bogus)


def test_truncated_mcap(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    with McapWriter(path) as w:
        for f in _frames(4):
            w.write_frame(f)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError, match=r"x\.mcap: unreadable MCAP: it ends inside a record .* \(cut short\)"):
        list(McapRecording(path))


def test_camera_that_stops_sending_times_out_then_recovers(tmp_path: Path) -> None:
    """A producer that goes silent: reads raise FrameTimeout (never a stale frame), reconnect runs, frames return."""
    frames = _frames(3)
    sending = threading.Event()
    sending.set()
    reconnects = []
    i = [0]

    def grab(timeout_s: float) -> Frame | None:
        if not sending.wait(timeout_s):
            return None
        time.sleep(0.01)
        f = frames[i[0] % 3]
        i[0] += 1
        return f

    reader = BackgroundReader("test-camera", grab, reconnect=lambda: reconnects.append(1), reconnect_after_s=0.2)
    try:
        first = reader.read(1.0)
        assert any(first is f for f in frames)
        sending.clear()
        time.sleep(0.05)
        reader.read(0.5)  # at most one frame was in flight
        with pytest.raises(FrameTimeout, match="test-camera: no new frame within 0.30 s"):
            reader.read(0.3)
        time.sleep(0.3)
        assert reconnects, "the reader should try to reconnect after reconnect_after_s of silence"
        sending.set()
        again = reader.read(1.0)
        assert any(again is f for f in frames)
    finally:
        reader.close()
