"""SessionFactory on small ONNX graphs built here with onnx.helper (real onnxruntime sessions)."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper

from runtime.artifacts.sessions import SessionError, SessionFactory, _eval_dim, physical_cores, warmup_feeds
from runtime.errors import ConfigError


class FolderBuild:
    """The part of the `Build` interface the factory reads, over a folder of .onnx files and a manifest dict."""

    def __init__(self, root: Path, artifacts: dict[str, dict], decoder: dict | None = None) -> None:
        self.root = root
        self.artifacts = artifacts
        self.decoder = decoder

    def has(self, name: str) -> bool:
        return name in self.artifacts

    def path(self, name: str) -> Path:
        return self.root / self.artifacts[name]["path"]

    def artifact(self, name: str) -> dict:
        return self.artifacts[name]


def _save(graph: onnx.GraphProto, path: Path) -> None:
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, path)


def _scale_graph(dims: list) -> onnx.GraphProto:
    """y = 2 * x + 1 with x of the given (possibly symbolic) shape."""
    two = helper.make_tensor("two", TensorProto.FLOAT, [], [2.0])
    one = helper.make_tensor("one", TensorProto.FLOAT, [], [1.0])
    nodes = [helper.make_node("Mul", ["x", "two"], ["t"]), helper.make_node("Add", ["t", "one"], ["y"])]
    return helper.make_graph(
        nodes,
        "scale",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, dims)],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, dims)],
        initializer=[two, one],
    )


@pytest.fixture()
def scale_build(tmp_path: Path) -> FolderBuild:
    _save(_scale_graph(["batch", 3, "n"]), tmp_path / "scale.onnx")
    return FolderBuild(tmp_path, {"scale": {"path": "scale.onnx", "inputs": {"x": {"shape": ["batch", 3, 5]}}}})


def test_session_runs_with_the_house_options(scale_build: FolderBuild) -> None:
    f = SessionFactory(scale_build)
    sess = f.session("scale")
    x = np.arange(6, dtype=np.float32).reshape(1, 3, 2)
    np.testing.assert_allclose(sess.run(None, {"x": x})[0], 2 * x + 1)
    assert f.provider("scale") == "CPUExecutionProvider"
    opts = sess.get_session_options()
    assert opts.intra_op_num_threads == physical_cores()
    assert opts.graph_optimization_level == ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    assert f.session("scale") is sess, "sessions are created once and cached"
    t = f.timings("scale")
    assert t["create_s"] > 0 and t["warmup_s"] > 0


def test_explicit_threads_are_used(scale_build: FolderBuild) -> None:
    assert SessionFactory(scale_build, threads=1).session("scale").get_session_options().intra_op_num_threads == 1
    with pytest.raises(ConfigError, match="threads"):
        SessionFactory(scale_build, threads=0)


def test_only_the_named_sessions_spin(scale_build: FolderBuild) -> None:
    """Idle workers spin-wait only in the sessions named in `spinning` (the decoder by default)."""
    key = "session.intra_op.allow_spinning"
    assert SessionFactory(scale_build).session("scale").get_session_options().get_session_config_entry(key) == "0"
    spun = SessionFactory(scale_build, spinning=("scale",)).session("scale")
    assert spun.get_session_options().get_session_config_entry(key) == "1"


def test_shape_varying_graphs_plan_per_call_and_the_vision_towers_keep_their_plan(scale_build: FolderBuild) -> None:
    """Memory-pattern plans are kept per input shape by ORT: off for the graphs whose shapes vary (the soak's RSS grows
    without bound otherwise), on for the fixed-shape vision towers. Every session keeps the CPU arena (the memory
    bounds its encoder calls, `instances.MAX_PAIRS_PER_CALL`)."""
    factory = SessionFactory(scale_build)
    instance, decoder, clip = (factory.options(n) for n in ("instance_encoder", "decoder", "memory_clip"))
    assert not instance.enable_mem_pattern and instance.enable_cpu_mem_arena
    assert not decoder.enable_mem_pattern and decoder.enable_cpu_mem_arena
    assert clip.enable_mem_pattern and clip.enable_cpu_mem_arena


def test_physical_cores_counts_each_core_once() -> None:
    """Independent count from /proc/cpuinfo: distinct (physical id, core id) pairs of the CPUs we may use."""
    allowed = os.sched_getaffinity(0)
    pairs = set()
    cpu = phys = None
    for line in Path("/proc/cpuinfo").read_text().splitlines() + [""]:
        key, _, val = line.partition(":")
        key, val = key.strip(), val.strip()
        if key == "processor":
            cpu = int(val)
        elif key == "physical id":
            phys = val
        elif key == "core id" and cpu in allowed:
            pairs.add((phys, val))
    expected = len(pairs) if pairs else len(allowed)
    assert physical_cores() == expected


def test_warmup_uses_manifest_shapes_and_fails_clearly(tmp_path: Path) -> None:
    """The manifest says x is [4] but the graph wants [2]: warm-up must fail naming the file."""
    _save(_scale_graph([2]), tmp_path / "fixed.onnx")
    build = FolderBuild(tmp_path, {"fixed": {"path": "fixed.onnx", "inputs": [{"name": "x", "shape": [4]}]}})
    with pytest.raises(SessionError, match=r"warm-up of .*fixed\.onnx"):
        SessionFactory(build).session("fixed")


def test_symbolic_dims_are_consistent() -> None:
    values: dict[str, int] = {}
    assert _eval_dim("past_len", values) == 0
    assert _eval_dim("seq", values) == 1
    assert _eval_dim("past_len + seq", values) == 1
    assert _eval_dim("2*seq + 3", values) == 5
    assert _eval_dim("s0 // 4", values) == 0


def test_decoder_warmup_is_a_prefill_of_one_token(tmp_path: Path) -> None:
    """Past [1,kvh,0,hd], embeds [1,1,H], masks [1,1]: a graph that concatenates past and new keys accepts them."""
    kvh, hd = 2, 4
    h = kvh * hd
    nodes = [
        helper.make_node("Reshape", ["inputs_embeds", "kshape"], ["newk"]),
        helper.make_node("Transpose", ["newk"], ["newk_t"], perm=[0, 2, 1, 3]),
        helper.make_node("Concat", ["past_key_values.0.key", "newk_t"], ["present.0.key"], axis=2),
        helper.make_node("Cast", ["attention_mask"], ["am"], to=TensorProto.FLOAT),
        helper.make_node("ReduceSum", ["present.0.key", "axes13"], ["per_pos"], keepdims=0),
        helper.make_node("Add", ["per_pos", "am"], ["logits"]),
    ]
    graph = helper.make_graph(
        nodes,
        "dec",
        [
            helper.make_tensor_value_info("inputs_embeds", TensorProto.FLOAT, [1, "S", h]),
            helper.make_tensor_value_info("attention_mask", TensorProto.INT64, [1, "T"]),
            helper.make_tensor_value_info("past_key_values.0.key", TensorProto.FLOAT, [1, kvh, "P", hd]),
        ],
        [
            helper.make_tensor_value_info("logits", TensorProto.FLOAT, [1, "T"]),
            helper.make_tensor_value_info("present.0.key", TensorProto.FLOAT, [1, kvh, "T", hd]),
        ],
        initializer=[
            helper.make_tensor("kshape", TensorProto.INT64, [4], [1, -1, kvh, hd]),
            helper.make_tensor("axes13", TensorProto.INT64, [2], [1, 3]),
        ],
    )
    _save(graph, tmp_path / "decoder.onnx")
    decoder = {"num_kv_heads": kvh, "head_dim": hd, "hidden_size": h, "num_layers": 1}
    build = FolderBuild(tmp_path, {"decoder": {"path": "decoder.onnx"}}, decoder=decoder)
    f = SessionFactory(build)
    feeds = warmup_feeds(f.session("decoder"), build.artifact("decoder"), decoder)
    assert feeds["past_key_values.0.key"].shape == (1, kvh, 0, hd)
    assert feeds["inputs_embeds"].shape == (1, 1, h)
    assert feeds["attention_mask"].shape == (1, 1) and feeds["attention_mask"].dtype == np.int64
    assert feeds["attention_mask"].all(), "the attention mask of the warm-up marks its one token as real"


def test_unknown_and_unavailable_providers(scale_build: FolderBuild, caplog: pytest.LogCaptureFixture) -> None:
    with pytest.raises(ConfigError, match="unknown execution provider 'openvino'"):
        SessionFactory(scale_build, providers=("openvino",))
    if "TensorrtExecutionProvider" in ort.get_available_providers():  # a GPU machine: TRT must really be used
        f = SessionFactory(scale_build, providers=("tensorrt",), trt_cache_dir=scale_build.root / "trt")
        assert f.provider("scale") == "TensorrtExecutionProvider"
        return
    with pytest.raises(ConfigError, match="tensorrt.*not in this onnxruntime build"):
        SessionFactory(scale_build, providers=("tensorrt",))
    with caplog.at_level(logging.WARNING, logger="runtime.artifacts.sessions"):
        f = SessionFactory(scale_build, providers=("tensorrt", "cpu"), allow_fallback=True)
    assert f.provider("scale") == "CPUExecutionProvider"
    assert any("falling back" in r.message for r in caplog.records)


def test_missing_and_corrupt_artifacts(tmp_path: Path) -> None:
    (tmp_path / "bad.onnx").write_bytes(b"this is not a protobuf")
    build = FolderBuild(tmp_path, {"gone": {"path": "gone.onnx"}, "bad": {"path": "bad.onnx"}})
    f = SessionFactory(build)
    with pytest.raises(SessionError, match=r"gone\.onnx does not exist"):
        f.session("gone")
    with pytest.raises(SessionError, match=r"cannot open .*bad\.onnx"):
        f.session("bad")
    with pytest.raises(SessionError, match="no artifact 'clip'"):
        f.session("clip")
