"""A random state dict with the released `dynam3d.pth` key names loads into models/; its ONNX export matches torch."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest

pytest.importorskip("torch", reason="needs the [export] extra")
import torch

from export.onnx_io import export_module
from models.errors import ModelError
from models.loaders import load_memory_checkpoint
from models.memory import Dynam3DMemoryNets, InstanceEncoder, MergeDiscriminator, ZoneEncoder

W = 128  # the layout is the reference's; the width is cut from 768 to keep the test fast


def reference_keys(w: int) -> dict[str, tuple[int, ...]]:
    """Key names and shapes as listed in dynam3d-reference.md §8.2 (written out here, not read from models/)."""
    keys: dict[str, tuple[int, ...]] = {}
    for mlp, d_in in (("patch_to_instance_position_embedding", 7), ("instance_to_zone_position_embedding", 4)):
        keys |= {f"{mlp}.0.weight": (w, d_in), f"{mlp}.0.bias": (w,), f"{mlp}.1.weight": (w,),
                 f"{mlp}.1.bias": (w,), f"{mlp}.3.weight": (w, w), f"{mlp}.3.bias": (w,)}
    keys["aggregate_patch_to_instance_embedding"] = (1, w)
    keys["aggregate_instance_to_zone_embedding"] = (1, w)
    for enc in ("aggregate_patch_to_instance_encoder", "aggregate_instance_to_zone_encoder"):
        for i in (0, 1):
            p = f"{enc}.layers.{i}."
            keys |= {p + "self_attn.in_proj_weight": (3 * w, w), p + "self_attn.in_proj_bias": (3 * w,),
                     p + "self_attn.out_proj.weight": (w, w), p + "self_attn.out_proj.bias": (w,),
                     p + "linear1.weight": (4 * w, w), p + "linear1.bias": (4 * w,),
                     p + "linear2.weight": (w, 4 * w), p + "linear2.bias": (w,),
                     p + "norm1.weight": (w,), p + "norm1.bias": (w,), p + "norm2.weight": (w,), p + "norm2.bias": (w,)}
        keys |= {f"{enc}.norm.weight": (w,), f"{enc}.norm.bias": (w,)}
    d = "instance_merge_discriminator"
    keys |= {f"{d}.0.weight": (4 * w, 2 * w + 3), f"{d}.0.bias": (4 * w,), f"{d}.1.weight": (4 * w,),
             f"{d}.1.bias": (4 * w,), f"{d}.3.weight": (2, 4 * w), f"{d}.3.bias": (2,)}
    return keys


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory) -> tuple[Path, dict[str, torch.Tensor]]:
    g = torch.Generator().manual_seed(7)
    sd = {k: torch.randn(s, generator=g) * 0.05 + (1.0 if k.endswith("norm1.weight") else 0.0)
          for k, s in reference_keys(W).items()}
    path = tmp_path_factory.mktemp("ckpt") / "dynam3d.pth"
    # as a VLN checkpoint stores it, with the renderer keys convert_ckpt.py leaves in
    wrapped = {f"net.module.feature_fields.{k}": v for k, v in sd.items()}
    wrapped["net.module.feature_fields.nerf_encoder.params"] = torch.zeros(10)
    wrapped["net.module.rgb_encoder.model.visual.proj"] = torch.zeros(3, 3)
    torch.save({"state_dict": wrapped, "iteration": 1}, path)
    return path, sd


@pytest.fixture(scope="module")
def nets(ckpt) -> Dynam3DMemoryNets:
    n = Dynam3DMemoryNets(W).eval()
    report = load_memory_checkpoint(n, ckpt[0])
    assert report.missing == [] and report.unexpected == ["nerf_encoder.params"]
    return n


def test_every_reference_key_is_loaded_with_its_values(nets, ckpt) -> None:
    own = nets.state_dict()
    assert set(own) == set(ckpt[1])
    for k, v in ckpt[1].items():
        assert torch.equal(own[k], v), k


def _reference_instance(nets: Dynam3DMemoryNets, f: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
    """Reference §4.2 for one segment: X = [q; f + MLP(e)], unbatched, unpadded, output token 0."""
    x = torch.cat([nets.aggregate_patch_to_instance_embedding, f + nets.patch_to_instance_position_embedding(e)])
    return nets.aggregate_patch_to_instance_encoder(x[None])[0, 0]


def test_batched_masked_encoder_equals_one_segment_at_a_time(nets) -> None:
    rng = np.random.default_rng(0)
    counts = [5, 1, 12]
    n = max(counts)
    f = torch.from_numpy(rng.standard_normal((3, n, W)).astype(np.float32))
    e = torch.from_numpy(rng.standard_normal((3, n, 7)).astype(np.float32))
    mask = torch.arange(n)[None] < torch.tensor(counts)[:, None]
    f[~mask] = 1e3  # garbage in the padding must not leak
    with torch.no_grad():
        batched = nets.encode_instances(f, e, mask)
        for i, c in enumerate(counts):
            torch.testing.assert_close(batched[i], _reference_instance(nets, f[i, :c], e[i, :c]), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("which", ["instance", "zone", "discriminator"])
def test_onnx_matches_torch_at_three_sizes(nets, tmp_path: Path, which: str) -> None:
    rng = np.random.default_rng(1)
    if which == "discriminator":
        mod, names, out = MergeDiscriminator(nets), ["old_features", "new_features", "delta"], ["logits"]
        dyn = {k: {0: "pairs"} for k in names}
        sizes = [(1,), (4,), (33,)]
        make = lambda p: [rng.standard_normal((p, W)), rng.standard_normal((p, W)), rng.standard_normal((p, 3))]  # noqa: E731
    else:
        pos = 7 if which == "instance" else 4
        mod = InstanceEncoder(nets) if which == "instance" else ZoneEncoder(nets)
        names, out = ["features", "pos_features", "mask"], ["embedding"]
        dyn = {k: {0: "batch", 1: "points"} for k in names}
        sizes = [(2, 9), (6, 31), (1, 150)]

        def make(b, n):
            mask = np.arange(n)[None] < rng.integers(1, n + 1, size=b)[:, None]
            # the instance encoder takes the memory's float16 rows: the same float16 values go to torch and ORT
            f = rng.standard_normal((b, n, W)).astype(np.float16 if which == "instance" else np.float32)
            return [f, rng.standard_normal((b, n, pos)), mask]
    as_input = lambda a: a if a.dtype in (bool, np.float16) else np.asarray(a, np.float32)  # noqa: E731
    sample = [torch.from_numpy(as_input(a)) for a in make(*sizes[1])]
    path = export_module(mod, tuple(sample), tmp_path / f"{which}.onnx", names, out, dyn)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    want = "tensor(float16)" if which == "instance" else "tensor(float)"
    assert sess.get_inputs()[0].type == want
    for size in sizes:
        arrays = [as_input(a) for a in make(*size)]
        with torch.no_grad():
            ref = mod(*[torch.from_numpy(a) for a in arrays]).numpy()
        got = sess.run(None, dict(zip(names, arrays)))[0]
        assert got.shape == ref.shape == ((size[0], W) if which != "discriminator" else (size[0], 2))
        np.testing.assert_allclose(got, ref, atol=2e-5, rtol=1e-4)


def test_a_build_with_a_float32_instance_input_still_runs_and_gives_the_same_memory(nets, tmp_path: Path) -> None:
    """Builds exported before the float16 input (a float32 `features`) keep working: OnnxMemoryNetworks reads each
    graph's input type, feeds the old one float32, and the memory after the same frames is the same as with the
    float16-input graph of the same weights (the cast inside the graph gives the same floats as the host's)."""
    from runtime.memory import Memory, MemoryConfig
    from runtime.memory.onnx_networks import OnnxMemoryNetworks
    from tests.memory_state_hash import state_hash
    from tests.test_memory_support import cell_labels, make_frame, pose_looking, room_boxes

    rng = np.random.default_rng(3)
    names = ["features", "pos_features", "mask"]
    dyn = {k: {0: "batch", 1: "points"} for k in names}

    def sample(dtype, pos):
        return (torch.from_numpy(rng.standard_normal((2, 9, W)).astype(dtype)),
                torch.from_numpy(rng.standard_normal((2, 9, pos)).astype(np.float32)), torch.ones(2, 9, dtype=bool))

    def session(mod, args, name, inputs, out, axes):
        path = export_module(mod, args, tmp_path / f"{name}.onnx", inputs, out, axes)
        return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])

    shared = {"zone_encoder": session(ZoneEncoder(nets), sample(np.float32, 4), "zone", names, ["embedding"], dyn),
              "merge_discriminator": session(
                  MergeDiscriminator(nets), tuple(torch.randn(3, s) for s in (W, W, 3)), "disc",
                  ["old_features", "new_features", "delta"], ["logits"],
                  {k: {0: "pairs"} for k in ("old_features", "new_features", "delta")})}
    hashes, dtypes = [], []
    for dtype in (np.float32, np.float16):
        enc = session(InstanceEncoder(nets), sample(dtype, 7), f"instance_{np.dtype(dtype).name}", names,
                      ["embedding"], dyn)
        onnx_nets = OnnxMemoryNetworks({"instance_encoder": enc, **shared}, W)
        dtypes.append(onnx_nets.instance_feature_dtype)
        mem = Memory(onnx_nets, "paper", MemoryConfig(feature_dim=W, max_points_per_encoding=64))
        mem.warm_up()
        frame_rng = np.random.default_rng(0)
        for i in range(3):
            frame = make_frame(room_boxes(), pose_looking(0, 0, 1.0, yaw=0.6 * i + 0.8, pitch_down=0.3), i)
            mem.update(frame, frame_rng.standard_normal((576, W)).astype(np.float16), cell_labels(frame))
        assert len(mem.instances) >= 1
        hashes.append(state_hash(mem))
    assert dtypes == [np.float32, np.float16]
    assert hashes[0] == hashes[1]


def test_wrong_shape_and_missing_key_are_refused(ckpt, tmp_path: Path) -> None:
    sd = dict(ckpt[1])
    sd["patch_to_instance_position_embedding.0.weight"] = torch.zeros(W, 6)
    bad = tmp_path / "bad.pth"
    torch.save(sd, bad)
    with pytest.raises(ModelError, match=r"wrong shape.*patch_to_instance_position_embedding\.0\.weight"):
        load_memory_checkpoint(Dynam3DMemoryNets(W), bad)
    sd = dict(ckpt[1])
    del sd["instance_merge_discriminator.3.bias"]
    torch.save(sd, bad)
    with pytest.raises(ModelError, match=r"missing.*instance_merge_discriminator\.3\.bias"):
        load_memory_checkpoint(Dynam3DMemoryNets(W), bad)
    with pytest.raises(ModelError, match="wrong shape"):
        load_memory_checkpoint(Dynam3DMemoryNets(256), ckpt[0])  # a width-128 file into the 256 preset
