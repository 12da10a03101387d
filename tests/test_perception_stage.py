"""The Perception stage on the tiny build (real ORT sessions), and its FastSAM path on a planted graph."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from runtime.artifacts.manifest import load_build
from runtime.artifacts.sessions import SessionFactory
from runtime.compat import get_compat
from runtime.frames.frame import Frame
from runtime.perception.preprocess import clip_pixel_values, resize_and_crop
from runtime.perception.stage import Perception


def _frame(rgb: np.ndarray | None = None) -> Frame:
    if rgb is None:
        rgb = np.full((480, 640, 3), 120, np.uint8)
        rgb[100:300, 200:400] = (200, 30, 30)
    depth = np.full((480, 640), 3.0, np.float32)
    depth[100:300, 200:400] = 1.5
    K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
    return Frame(rgb=rgb, depth_m=depth, K=K, stamp_s=0.0, depth_scale_m=0.001)


@pytest.fixture(scope="module")
def sessions(tiny_build: Path) -> SessionFactory:
    return SessionFactory(load_build(tiny_build))


def test_features_segments_and_tower_input(sessions: SessionFactory) -> None:
    frame = _frame()
    with Perception(sessions, get_compat("reference")) as perc:
        out = perc(frame)
    d = sessions.build.feature_dim
    assert out.patch_features.shape == (24, 24, d) and out.patch_features.dtype == np.float16
    pv = clip_pixel_values(resize_and_crop(frame.rgb))
    np.testing.assert_array_equal(out.vision_pixel_values, pv)
    (ref,) = sessions.session("memory_clip").run(["patch_features_ln_post"], {"pixel_values": pv})
    np.testing.assert_allclose(out.patch_features.astype(np.float32), ref[0].reshape(24, 24, d), rtol=2e-3, atol=2e-3)
    assert out.segment_source == "depth_color"
    assert out.num_segments == 2, "wall and red block"
    assert set(out.timings_ms) >= {"clip", "segment", "total"}


def test_profile_picks_the_clip_output(sessions: SessionFactory) -> None:
    frame = _frame()
    no_ln = replace(get_compat("paper"), clip_ln_post=False)
    with Perception(sessions, no_ln) as perc:
        out = perc(frame)
    (ref,) = sessions.session("memory_clip").run(["patch_features_no_ln"], {"pixel_values": out.vision_pixel_values})
    np.testing.assert_allclose(out.patch_features.astype(np.float32), ref[0].reshape(24, 24, -1), rtol=2e-3, atol=2e-3)


def test_overlap_gives_the_same_result_as_sequential(sessions: SessionFactory) -> None:
    frame = _frame()
    prof = get_compat("reference")
    with Perception(sessions, prof, overlap=True) as a, Perception(sessions, prof, overlap=False) as b:
        ra, rb = a(frame), b(frame)
    np.testing.assert_array_equal(ra.patch_features, rb.patch_features)
    np.testing.assert_array_equal(ra.segments, rb.segments)


class _WithFastSam:
    """The tiny build plus one extra artifact `fastsam` (a planted graph), for the FastSAM path of the stage."""

    def __init__(self, build, fastsam_path: Path) -> None:
        self._b, self._fs = build, fastsam_path
        self.root, self.decoder = build.root, build.decoder

    def has(self, name: str) -> bool:
        return name == "fastsam" or self._b.has(name)

    def path(self, name: str) -> Path:
        return self._fs if name == "fastsam" else self._b.path(name)

    def artifact(self, name: str) -> dict:
        return {"path": self._fs.name} if name == "fastsam" else self._b.artifact(name)


def _channel0_fastsam(path: Path) -> Path:
    """Anchor 0: the whole 64 px input, score 0.9. Anchor 1: the left half, score 0.5 * mean(input channel 0), so it
    is detected (and overwrites the left half of anchor 0's label) only when channel 0 is bright."""
    s, nm = 64, 32
    base = np.zeros((1, 37, 2), np.float32)
    base[0, :5, 0] = [32, 32, 64, 64, 0.9]
    base[0, :4, 1] = [16, 32, 32, 64]
    base[0, 5, :] = 1.0
    onehot = np.zeros((1, 37, 2), np.float32)
    onehot[0, 4, 1] = 0.5
    nodes = [
        helper.make_node("Slice", ["images", "st", "en", "ax"], ["c0"]),
        helper.make_node("ReduceMean", ["c0"], ["m"], keepdims=0),
        helper.make_node("Mul", ["onehot", "m"], ["sc"]),
        helper.make_node("Add", ["base", "sc"], ["output0"]),
        helper.make_node("Identity", ["protos"], ["output1"]),
    ]
    graph = helper.make_graph(
        nodes,
        "channel0",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, s, s])],
        [
            helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, 37, 2]),
            helper.make_tensor_value_info("output1", TensorProto.FLOAT, [1, nm, s // 4, s // 4]),
        ],
        initializer=[
            numpy_helper.from_array(np.array([0], np.int64), "st"),
            numpy_helper.from_array(np.array([1], np.int64), "en"),
            numpy_helper.from_array(np.array([1], np.int64), "ax"),
            numpy_helper.from_array(base, "base"),
            numpy_helper.from_array(onehot, "onehot"),
            numpy_helper.from_array(np.full((1, nm, s // 4, s // 4), 10.0, np.float32), "protos"),
        ],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, path)
    return path


def test_fastsam_channel_order_follows_the_profile(tiny_build: Path, tmp_path: Path) -> None:
    """A pure red frame: RGB (paper) puts red in channel 0 -> anchor 1 is kept -> 2 segments (left / right of crop
    column 168, i.e. cells c < 12 and c >= 12); the reference profile swaps to BGR, channel 0 is 0 -> 1 segment."""
    build = _WithFastSam(load_build(tiny_build), _channel0_fastsam(tmp_path / "fastsam.onnx"))
    red = np.zeros((480, 640, 3), np.uint8)
    red[..., 0] = 255
    f = SessionFactory(build)
    with Perception(f, get_compat("paper")) as perc:
        out = perc(_frame(red))
    assert out.segment_source == "fastsam"
    want = np.zeros((24, 24), np.int32)
    want[:, :12] = 1
    np.testing.assert_array_equal(out.segments, want)
    with Perception(f, get_compat("reference")) as perc:
        out = perc(_frame(red))
    np.testing.assert_array_equal(out.segments, np.zeros((24, 24), np.int32))
