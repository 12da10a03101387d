"""`OnnxMemoryNetworks` on the tiny build's real ORT sessions drives the memory end to end."""

from __future__ import annotations

import math

import numpy as np

from runtime.artifacts.manifest import load_build
from runtime.memory import Memory, MemoryConfig
from runtime.memory.onnx_networks import OnnxMemoryNetworks
from tests.test_memory_support import cell_labels, make_frame, pose_looking, room_boxes


def test_onnx_networks_shapes_and_memory_updates(tiny_build):
    build = load_build(tiny_build)
    nets = OnnxMemoryNetworks.from_build(build)
    d = nets.feature_dim
    rng = np.random.default_rng(0)
    mask = np.array([[True, True, False], [True, False, False]])
    emb = nets.encode_instances(rng.standard_normal((2, 3, d)), rng.standard_normal((2, 3, 7)), mask)
    assert emb.shape == (2, d) and np.isfinite(emb).all()
    assert nets.discriminate(emb, emb[::-1], np.zeros((2, 3))).shape == (2, 2)
    assert nets.fingerprint().startswith("sha256:")
    mem = Memory(nets, build.compat, MemoryConfig(feature_dim=d, max_points_per_encoding=64))
    for i in range(3):
        frame = make_frame(room_boxes(), pose_looking(0, 0, 1.0, yaw=0.6 * i + math.pi / 4, pitch_down=0.3), i)
        mem.update(frame, rng.standard_normal((576, d)).astype(np.float16), cell_labels(frame))
    assert len(mem.instances) >= 1 and len(mem.zones) >= 1
    out = mem.readout()
    assert out.instance_features.shape[1] == d


def test_size_classes_give_the_same_embeddings_as_one_padded_call(tiny_build):
    """A masked padding key changes nothing in the real encoder: per-class calls, one padded call and each set alone
    agree (measured bit-identical on the tiny and demo builds)."""
    from runtime.memory.instances import _padded_batch, centre_of, encode_point_sets
    from runtime.memory.store import PatchStore

    build = load_build(tiny_build)
    nets = OnnxMemoryNetworks.from_build(build)
    d = nets.feature_dim
    rng = np.random.default_rng(0)
    store = PatchStore(d, 1000)
    n = 3000
    store.insert((rng.standard_normal((n, 3)) * 2).astype(np.float32), rng.uniform(-3, 3, n).astype(np.float32),
                 rng.uniform(0, 1, n).astype(np.float32), rng.standard_normal((n, d)).astype(np.float16), seq=0)
    sets = [rng.choice(n, k, replace=False) for k in (1200, 700, 260, 40, 7, 1)]
    centres = np.stack([centre_of(store, s) for s in sets])
    by_class = encode_point_sets(nets, store, sets, centres, True)
    one_call = nets.encode_instances(*_padded_batch(store, sets, centres, True))
    alone = np.stack([nets.encode_instances(*_padded_batch(store, [s], centres[i : i + 1], True))[0]
                      for i, s in enumerate(sets)])
    np.testing.assert_allclose(by_class, one_call, atol=1e-6)
    np.testing.assert_allclose(by_class, alone, atol=1e-6)


class _Recording:
    """The real ORT networks, with the instance encoder's input shapes written down."""

    def __init__(self, nets: OnnxMemoryNetworks) -> None:
        self.nets, self.feature_dim, self.shapes = nets, nets.feature_dim, []

    def encode_instances(self, features, pos_features, mask):
        self.shapes.append(features.shape)
        return self.nets.encode_instances(features, pos_features, mask)

    def encode_zones(self, *args):
        return self.nets.encode_zones(*args)

    def discriminate(self, *args):
        return self.nets.discriminate(*args)


def test_warm_up_runs_the_largest_capped_call_once_and_stores_nothing(tiny_build):
    build = load_build(tiny_build)
    nets = _Recording(OnnxMemoryNetworks.from_build(build))
    d = nets.feature_dim
    capped = Memory(nets, build.compat, MemoryConfig(feature_dim=d, max_points_per_encoding=300))
    capped.warm_up()
    assert nets.shapes == [(1, 300, d)]
    assert capped.store.n_alive == 0 and len(capped.instances) == 0 and capped.frame_count == 0
    nets.shapes.clear()
    Memory(nets, build.compat, MemoryConfig(feature_dim=d)).warm_up()  # no cap: no largest call to make
    assert nets.shapes == []


def test_an_instance_encoder_whose_features_are_not_float_is_refused(tmp_path):
    """A graph whose `features` input is neither tensor(float) nor tensor(float16) (a hand-made or foreign file) is
    refused when the networks are made, naming the input and the fix, not at the first update."""
    import onnx
    import onnxruntime as ort
    import pytest
    from onnx import TensorProto, helper

    from runtime.errors import ConfigError

    graph = helper.make_graph([helper.make_node("Identity", ["features"], ["embedding"])], "odd",
                              [helper.make_tensor_value_info("features", TensorProto.INT64, [1, 4])],
                              [helper.make_tensor_value_info("embedding", TensorProto.INT64, [1, 4])])
    path = tmp_path / "odd.onnx"
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    with pytest.raises(ConfigError, match=r"instance_encoder input 'features' is tensor\(int64\).*re-export the build"):
        OnnxMemoryNetworks({"instance_encoder": sess, "zone_encoder": sess, "merge_discriminator": sess}, 4)
