"""Frame sources by name: the sim is found through its entry point, unknown names get a clear error."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest

from runtime.errors import ConfigError
from runtime.frames import Frame
from runtime.sources import FrameSource
from runtime.sources.open import is_recording_spec, open_source
from runtime.sources.registry import ClosedLoop, SourceOptions, plugin_names, register_source
from tests.conftest import REPO


def test_the_sim_registers_through_its_entry_point() -> None:
    assert "sim" in plugin_names()


def test_a_plugin_name_wins_over_a_folder_of_that_name(monkeypatch) -> None:
    monkeypatch.chdir(REPO)  # the repo has a folder named sim/
    assert (REPO / "sim").is_dir()
    assert not is_recording_spec("sim")
    assert is_recording_spec("./sim") and is_recording_spec("tests/data/static") and is_recording_spec("a.mcap")


def test_unknown_source_names_the_registered_ones() -> None:
    with pytest.raises(ConfigError, match=r"no frame source named 'lidar'.*sim"):
        open_source("lidar")


class _OneFrame(FrameSource):
    name = "one"

    def read(self, timeout_s: float = 1.0) -> Frame:
        return Frame(rgb=np.zeros((4, 4, 3), np.uint8), depth_m=np.ones((4, 4), np.float32), K=np.eye(3),
                     stamp_s=1.0, depth_scale_m=0.001)


class _Plugin:
    name = "one-frame"

    def open_frames(self, options: SourceOptions) -> FrameSource:
        return _OneFrame()

    def open_closed_loop(self, options, limits, dry_run, stack: contextlib.ExitStack) -> ClosedLoop:
        raise NotImplementedError


def test_a_registered_plugin_opens_by_name() -> None:
    register_source(_Plugin())
    frame = open_source("one-frame").read()
    assert frame.depth_m.shape == (4, 4)
