"""`ReadAhead` returns exactly what the wrapped recording returns, errors included and in the same places."""

from __future__ import annotations

import shutil
import threading
from pathlib import Path

import numpy as np
import pytest

from runtime.errors import EndOfStream, FrameError, FrameTimeout
from runtime.frames.frame import Frame
from runtime.sources.read_ahead import ReadAhead
from runtime.sources.source import FrameSource
from runtime.sources.tum import TumFolder
from tests.conftest import REPO

STATIC = REPO / "tests" / "data" / "static"


def _outcomes(source: FrameSource, reads: int) -> list[tuple]:
    """What `reads` calls of `read` give: ("frame", index, rgb, depth, pose) or ("error", type, message)."""
    out: list[tuple] = []
    for _ in range(reads):
        try:
            f = source.read(5.0)
            out.append(("frame", f.index, f.rgb, f.depth_m, f.T_world_cam))
        except (EndOfStream, FrameError) as exc:
            out.append(("error", type(exc), str(exc)))
    return out


def _same(a: list[tuple], b: list[tuple]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x[:2] == y[:2]
        if x[0] == "frame":
            np.testing.assert_array_equal(x[2], y[2])
            np.testing.assert_array_equal(x[3], y[3])
            np.testing.assert_array_equal(x[4], y[4])
        else:
            assert x[2] == y[2]


def test_same_frames_in_order_then_end_of_stream() -> None:
    n = len(TumFolder(STATIC))
    want = _outcomes(TumFolder(STATIC), n + 2)
    with ReadAhead(TumFolder(STATIC), depth=3) as ahead:
        got = _outcomes(ahead, n + 2)
        assert ahead.calibration.width == 320  # attributes are the recording's
    _same(got, want)
    assert [g[1] for g in got[:n]] == list(range(n))
    assert got[-1][1] is EndOfStream and got[-2][1] is EndOfStream


def test_a_damaged_frame_raises_where_the_recording_raises(tmp_path: Path) -> None:
    root = tmp_path / "damaged"
    shutil.copytree(STATIC, root)
    listed = [line.split()[1] for line in (root / "rgb.txt").read_text().splitlines() if not line.startswith("#")]
    victims = [root / name for name in listed[3:5]]  # frames 3 and 4
    for victim in victims:
        victim.write_bytes(victim.read_bytes()[:300])
    want = _outcomes(TumFolder(root), 8)
    with ReadAhead(TumFolder(root)) as ahead:
        got = _outcomes(ahead, 8)
    _same(got, want)
    assert [g[0] for g in got] == ["frame"] * 3 + ["error"] * 2 + ["frame"] * 3
    assert victims[0].name in got[3][2]


class _Gated(FrameSource):
    """A recording whose next frame is released by the test (stands for a slow disk)."""

    def __init__(self) -> None:
        self.release = threading.Semaphore(0)
        self.closed = False
        self.count = 0

    def read(self, timeout_s: float = 1.0) -> Frame:
        self.release.acquire()
        self.count += 1
        return Frame(rgb=np.zeros((2, 2, 3), np.uint8), depth_m=np.ones((2, 2)), K=np.eye(3), stamp_s=self.count,
                     depth_scale_m=0.001, index=self.count - 1)

    def close(self) -> None:
        self.closed = True
        self.release.release()


def test_timeout_when_nothing_is_decoded_then_the_frame_comes() -> None:
    gated = _Gated()
    ahead = ReadAhead(gated, depth=1)
    with pytest.raises(FrameTimeout, match="read-ahead"):
        ahead.read(0.05)
    gated.release.release()
    assert ahead.read(2.0).index == 0
    ahead.close()
    assert gated.closed and not ahead._thread.is_alive()
    ahead.close()  # twice is fine


def test_reads_ahead_no_further_than_its_depth() -> None:
    gated = _Gated()
    for _ in range(10):
        gated.release.release()
    ahead = ReadAhead(gated, depth=2)
    assert ahead.read(2.0).index == 0
    deadline = threading.Event()
    deadline.wait(0.2)
    # one returned, two queued, at most one more in the worker's hands waiting for room
    assert gated.count <= 4
    ahead.close()


def test_an_mcap_recording_reads_the_same_ahead(tmp_path: Path) -> None:
    """The loop's other replay format: frames of an MCAP written from the fixture come back identical."""
    from runtime.sources.mcap_recording import McapRecording, McapWriter

    path = tmp_path / "run.mcap"
    with McapWriter(path) as writer:
        for frame in list(TumFolder(STATIC))[:6]:
            writer.write_frame(frame)
    assert McapRecording.decodes_in_read and TumFolder.decodes_in_read
    want = _outcomes(McapRecording(path), 8)
    with ReadAhead(McapRecording(path)) as ahead:
        got = _outcomes(ahead, 8)
    _same(got, want)
    assert [g[0] for g in got] == ["frame"] * 6 + ["error"] * 2


def test_replays_of_file_readers_read_ahead_and_realsense_files_do_not(real_d435_bag: Path) -> None:
    """`dynam3d run --source` wraps TUM folders and MCAP files; a .bag has its own playback thread and pacing."""
    from runtime.loop.app import _open_recording

    with _open_recording(str(STATIC)) as tum:
        assert isinstance(tum, ReadAhead) and tum.read(5.0).index == 0
    with _open_recording(str(real_d435_bag)) as bag:
        assert not isinstance(bag, ReadAhead)
