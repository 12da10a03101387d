"""The CLIP input made ahead by a reader thread: same result as making it in the step, used only for its own frame."""

from __future__ import annotations

import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from runtime.artifacts.manifest import load_build
from runtime.artifacts.sessions import SessionFactory
from runtime.compat import get_compat
from runtime.errors import FrameError
from runtime.frames.frame import Frame
from runtime.loop.app import _open_recording
from runtime.perception.clip_input import KEY, prepare_clip_input, prepared_clip_input
from runtime.perception.preprocess import clip_pixel_values, resize_and_crop
from runtime.perception.stage import Perception
from runtime.sources.background import BackgroundReader
from runtime.sources.read_ahead import ReadAhead
from runtime.sources.tum import TumFolder
from tests.conftest import REPO

STATIC = REPO / "tests" / "data" / "static"


@pytest.fixture(scope="module")
def sessions(tiny_build: Path) -> SessionFactory:
    return SessionFactory(load_build(tiny_build))


def _frame(seed: int = 0, size: tuple[int, int] = (240, 320)) -> Frame:
    rng = np.random.default_rng(seed)
    h, w = size
    K = np.array([[300.0, 0, w / 2 - 0.5], [0, 300.0, h / 2 - 0.5], [0, 0, 1]])
    return Frame(rgb=rng.integers(0, 256, (h, w, 3), dtype=np.uint8), depth_m=np.full((h, w), 2.0, np.float32),
                 K=K, stamp_s=float(seed), depth_scale_m=0.001, index=seed)


def test_prepared_input_is_the_one_the_step_makes() -> None:
    frame = prepare_clip_input(_frame(size=(480, 640)))
    made = prepared_clip_input(frame)
    assert made is not None
    np.testing.assert_array_equal(made.crop, resize_and_crop(frame.rgb))
    np.testing.assert_array_equal(made.pixel_values, clip_pixel_values(resize_and_crop(frame.rgb)))
    assert (made.geometry.width, made.geometry.height) == (640, 480)


def test_perception_gives_the_same_result_with_or_without_the_prepared_input(sessions: SessionFactory) -> None:
    plain, ahead = _frame(3), prepare_clip_input(_frame(3))
    with Perception(sessions, get_compat("reference"), overlap=False) as perc:
        a, b = perc(plain), perc(ahead)
    assert KEY not in plain.prepared, "a step does not attach anything to the frame"
    np.testing.assert_array_equal(a.vision_pixel_values, b.vision_pixel_values)
    np.testing.assert_array_equal(a.patch_features, b.patch_features)
    np.testing.assert_array_equal(a.segments, b.segments)
    assert b.vision_pixel_values is ahead.prepared[KEY].pixel_values, "the prepared input was used, not remade"


def test_an_input_made_from_another_image_is_not_used(sessions: SessionFactory) -> None:
    frame = prepare_clip_input(_frame(1))
    other = replace(frame, rgb=_frame(2).rgb)  # same `prepared` dict, a different colour image
    assert prepared_clip_input(other) is None
    frame.rgb = frame.rgb.copy()  # equal pixels, but not the array it was made from
    assert prepared_clip_input(frame) is None
    with Perception(sessions, get_compat("reference"), overlap=False) as perc:
        out = perc(other)
    np.testing.assert_array_equal(out.vision_pixel_values, clip_pixel_values(resize_and_crop(other.rgb)))


def test_read_ahead_prepares_every_frame_and_delivers_the_same_frames() -> None:
    plain = TumFolder(STATIC)
    want = [plain.read() for _ in range(6)]
    with ReadAhead(TumFolder(STATIC), depth=2, prepare=prepare_clip_input) as ahead:
        got = [ahead.read(5.0) for _ in range(6)]
    for g, w in zip(got, want):
        assert g.index == w.index
        np.testing.assert_array_equal(g.rgb, w.rgb)
        made = prepared_clip_input(g)
        assert made is not None, f"frame {g.index} was not prepared"
        np.testing.assert_array_equal(made.pixel_values, clip_pixel_values(resize_and_crop(w.rgb)))


def test_a_failing_prepare_leaves_the_frame_unprepared_and_delivered() -> None:
    calls: list[int] = []

    def broken(frame: Frame) -> None:
        calls.append(frame.index)
        raise FrameError("cannot prepare")

    with ReadAhead(TumFolder(STATIC), depth=2, prepare=broken) as ahead:
        got = [ahead.read(5.0) for _ in range(3)]
    assert [g.index for g in got] == [0, 1, 2]
    assert all(KEY not in g.prepared for g in got)
    assert calls[:3] == [0, 1, 2]


def test_background_reader_prepares_the_newest_frame_without_holding_it_back() -> None:
    frames = [_frame(i) for i in range(3)]
    release = threading.Event()
    sent: list[int] = []

    def grab(timeout_s: float) -> Frame | None:
        if len(sent) < len(frames):
            sent.append(len(sent))
            return frames[sent[-1]]
        time.sleep(timeout_s)
        return None

    def slow_prepare(frame: Frame) -> None:
        release.wait(5.0)  # a preparer that has not finished must not delay `read`
        prepare_clip_input(frame)

    reader = BackgroundReader("test-camera", grab, prepare=slow_prepare, poll_s=0.02)
    try:
        first = reader.read(1.0)
        assert any(first is f for f in frames) and KEY not in first.prepared, "read did not wait for the preparer"
        release.set()
        deadline = time.monotonic() + 5.0
        while prepared_clip_input(frames[-1]) is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert prepared_clip_input(frames[-1]) is not None, "the newest frame should be prepared once idle"
    finally:
        reader.close()


def test_replay_sources_prepare_with_the_perceptions_preparer() -> None:
    with _open_recording(str(STATIC), Perception.prepare) as source:
        assert isinstance(source, ReadAhead) and source.prepare is Perception.prepare
        assert prepared_clip_input(source.read(5.0)) is not None
