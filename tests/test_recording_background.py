"""A run's recording written on its own thread (`BackgroundMcapWriter`): the same file as written in the step, a
write error raised at the next write or at close (never lost), writes dropped at a full queue counted in the file."""

from __future__ import annotations

import errno
from pathlib import Path

import numpy as np
import pytest

from runtime.errors import FrameError, RecordingError
from runtime.sources import open_recording
from runtime.sources.mcap_background import RECORDER_TOPIC, BackgroundMcapWriter
from runtime.sources.mcap_recording import McapRecording, McapWriter

FIXTURE = Path(__file__).parent / "data" / "static"
T_BASE_CAM = np.eye(4)


@pytest.fixture(scope="module")
def frames() -> list:
    with open_recording(FIXTURE) as source:
        return [f for _, f in zip(range(6), source, strict=False)]


def _write(writer, frames) -> None:
    for i, frame in enumerate(frames):
        writer.write_frame(frame)
        writer.write_json("/dynam3d/step", frame.stamp_s, {"step": i, "motions": [{"achieved": 0.25 * i}],
                                                           "pose": np.arange(3.0) + i})
        writer.write_cdr("/dynam3d/raw", "std_msgs/msg/String", "string data", int(frame.stamp_s * 1e9),
                         b"\x00\x01\x00\x00\x02\x00\x00\x00a\x00")


def test_a_recording_written_on_the_thread_is_the_file_written_in_the_step(tmp_path, frames) -> None:
    with McapWriter(tmp_path / "direct.mcap", T_base_cam=T_BASE_CAM) as direct:
        _write(direct, frames)
    background = BackgroundMcapWriter(McapWriter(tmp_path / "thread.mcap", T_base_cam=T_BASE_CAM))
    _write(background, frames)
    background.close()
    background.close()  # twice is fine
    assert background.written == 3 * len(frames) and not background.dropped and background.write_cpu_s > 0
    assert (tmp_path / "thread.mcap").read_bytes() == (tmp_path / "direct.mcap").read_bytes()
    with McapRecording(tmp_path / "thread.mcap") as rec:
        back = list(rec)
        steps = [r for _, _, r in rec.iter_json("/dynam3d/step")]
    assert len(back) == len(frames) and steps[2] == {"step": 2, "motions": [{"achieved": 0.5}], "pose": [2, 3, 4]}
    for got, want in zip(back, frames, strict=True):
        np.testing.assert_array_equal(got.rgb, want.rgb)
        np.testing.assert_allclose(got.depth_m, want.depth_m, atol=want.depth_scale_m / 2)
    with pytest.raises(RecordingError, match="closed"):
        background.write_frame(frames[0])


def test_a_full_disk_on_the_thread_is_raised_at_the_next_write_and_the_file_keeps_what_came_before(
        tmp_path, frames, monkeypatch) -> None:
    real = McapWriter.write_frame

    def write_frame(self, frame):
        if self.count == 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        real(self, frame)

    monkeypatch.setattr(McapWriter, "write_frame", write_frame)
    path = tmp_path / "full.mcap"
    writer = BackgroundMcapWriter(McapWriter(path))
    for frame in frames[:3]:
        writer.write_frame(frame)  # the third fails on the thread: the step that handed it over goes on
    _wait(lambda: writer.error is not None)
    with pytest.raises(RecordingError) as err:
        writer.write_json("/dynam3d/step", 1.0, {"step": 3})  # the next write says so
    assert str(path) in str(err.value) and "No space left" in str(err.value) and "free disk space" in str(err.value)
    writer.close()  # raised once already: close finishes the file quietly
    with McapRecording(path) as rec:
        assert sum(1 for _ in rec) == 2


def _wait(done, timeout_s: float = 10.0) -> None:
    import time

    deadline = time.monotonic() + timeout_s
    while not done() and time.monotonic() < deadline:
        time.sleep(0.002)


def test_an_error_after_the_last_write_is_raised_by_close(tmp_path, frames) -> None:
    import copy

    bad = copy.copy(frames[1])
    bad.instance_mask = np.full(bad.depth_m.shape, 70000, np.int64)  # ids beyond mono16
    path = tmp_path / "mask.mcap"
    writer = BackgroundMcapWriter(McapWriter(path))
    writer.write_frame(frames[0])
    writer.write_frame(bad)
    with pytest.raises(FrameError, match="renumber the instances"):
        writer.close()
    with McapRecording(path) as rec:  # as McapWriter leaves it: the bad frame's images went in before its mask
        assert sum(1 for _ in rec) == 2


def test_writes_dropped_while_the_disk_is_behind_are_counted_in_the_recording(tmp_path, frames) -> None:
    path = tmp_path / "behind.mcap"
    inner = McapWriter(path)
    writer = BackgroundMcapWriter(inner, capacity=2)
    with inner._lock:  # the disk stalls: the thread blocks inside its first write
        writer.write_frame(frames[0])
        _wait(writer._queue.empty)
        for frame in frames[1:]:
            writer.write_frame(frame)  # never waits
            writer.write_json("/dynam3d/step", frame.stamp_s, {"step": frame.index})
    writer.close()
    dropped = sum(writer.dropped.values())
    assert dropped == 2 * (len(frames) - 1) - 2 and writer.written == 1 + 2
    with McapRecording(path) as rec:
        assert sum(1 for _ in rec) == 2  # the first frame, and the one the queue held
        notes = [r for _, _, r in rec.iter_json(RECORDER_TOPIC)]
    assert notes == [{"dropped": writer.dropped}] and writer.dropped["frame"] >= 1

