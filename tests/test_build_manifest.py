"""The build loader refuses tampered, truncated or re-signed builds; `dynam3d verify` reports them (exit 1)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest

from runtime.artifacts.manifest import BuildError, load_build
from runtime.cli import main as cli_main

CONTRACT = ["memory_clip", "instance_encoder", "zone_encoder", "merge_discriminator", "vlm_vision",
            "patch_position_head", "instance_head", "zone_head", "embed_tokens", "decoder", "tokenizer"]


@pytest.fixture()
def build_copy(tiny_build: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "tiny"
    shutil.copytree(tiny_build, dst)
    return dst


def test_tiny_build_verifies_and_has_every_contract_artifact(tiny_build: Path) -> None:
    b = load_build(tiny_build)
    assert [n for n in CONTRACT if not b.has(n)] == []
    assert b.preset == "tiny" and b.compat == "paper"  # random weights: the profile follows them (issue 18)
    assert b.decoder["kv_layout"] == "concat" and b.decoder["num_layers"] >= 1
    # the manifest's signatures are the ones onnxruntime sees in the files
    for name in ("instance_encoder", "decoder", "memory_clip"):
        sess = ort.InferenceSession(str(b.path(name)), providers=["CPUExecutionProvider"])
        assert [i.name for i in sess.get_inputs()] == [i["name"] for i in b.artifact(name)["inputs"]]
        assert [o.name for o in sess.get_outputs()] == [o["name"] for o in b.artifact(name)["outputs"]]
    enc = b.artifact("instance_encoder")
    assert enc["inputs"][0]["shape"] == ["batch", "points", b.feature_dim]
    assert enc["inputs"][2]["dtype"] == "bool"
    clip = b.artifact("memory_clip")
    assert [o["name"] for o in clip["outputs"]] == ["patch_features_ln_post", "patch_features_no_ln"]
    assert clip["outputs"][0]["shape"][1:] == [576, b.feature_dim]
    table = np.load(b.path("embed_tokens"))
    assert table.shape == (b.decoder["vocab_size"], b.hidden_size)
    meta = b.artifact("decoder")["metadata"]
    assert meta["dynam3d.preset"] == "tiny" and "dynam3d.git_revision" in meta and "dynam3d.export_args" in meta
    tok_cfg = json.loads((tiny_build / "tokenizer_config.json").read_text())
    assert "chat_template" in tok_cfg


def test_one_flipped_byte_in_an_onnx_file_is_refused(build_copy: Path) -> None:
    victim = build_copy / "zone_encoder.onnx"
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0x01
    victim.write_bytes(bytes(data))
    with pytest.raises(BuildError, match="zone_encoder.onnx"):
        load_build(build_copy)
    load_build(build_copy, verify=False)  # the manifest itself is still readable


def test_signature_mismatch_is_refused_even_with_a_matching_hash(build_copy: Path) -> None:
    mpath = build_copy / "manifest.json"
    m = json.loads(mpath.read_text())
    m["artifacts"]["instance_encoder"]["inputs"][1]["shape"][2] = 6  # the file says 7
    mpath.write_text(json.dumps(m))
    with pytest.raises(BuildError, match="instance_encoder.onnx: inputs do not match"):
        load_build(build_copy)


def test_missing_file_and_missing_manifest_are_clear_errors(build_copy: Path, tmp_path: Path) -> None:
    (build_copy / "embed_tokens.npy").unlink()
    with pytest.raises(BuildError, match="embed_tokens.npy: listed in the manifest"):
        load_build(build_copy)
    (build_copy / "manifest.json").unlink()
    with pytest.raises(BuildError, match="no manifest.json"):
        load_build(build_copy)
    with pytest.raises(BuildError, match="does not exist"):
        load_build(tmp_path / "nowhere")


def test_verify_command_prints_parity_and_fails_on_tampering(build_copy: Path, capsys) -> None:
    assert cli_main(["verify", str(build_copy)]) == 0
    out = capsys.readouterr().out
    assert "decoder" in out and "greedy" in out and "all artifacts match" in out
    assert "logits [1, 1, " in out and "last input position only" in out
    with open(build_copy / "decoder.onnx", "r+b") as fh:
        fh.seek(100)
        b = fh.read(1)
        fh.seek(100)
        fh.write(bytes([b[0] ^ 0xFF]))
    assert cli_main(["verify", str(build_copy)]) == 1
    captured = capsys.readouterr()
    assert "FAIL" in captured.out and "decoder.onnx" in captured.out


def test_format_1_build_with_all_position_logits_is_refused_with_the_reexport_command(build_copy: Path) -> None:
    mpath = build_copy / "manifest.json"
    m = json.loads(mpath.read_text())
    m["format_version"] = 1  # what every export before the last-position decoder wrote
    m["artifacts"]["decoder"]["outputs"][0]["shape"] = [1, "sequence_length", m["decoder"]["vocab_size"]]
    mpath.write_text(json.dumps(m))
    with pytest.raises(BuildError, match=r"format_version 1 \(its decoder returns logits for every prompt position\), "
                                         r"this runtime reads 2 \(the decoder returns the last position's") as exc:
        load_build(build_copy, verify=False)
    assert f"dynam3d export --preset tiny --quant fp32 --out {build_copy} --force" in str(exc.value)
    assert cli_main(["verify", str(build_copy)]) == 1  # the CLI prints that one line and fails


def test_decoder_with_all_position_logits_is_refused_even_when_the_manifest_claims_format_2(build_copy: Path) -> None:
    mpath = build_copy / "manifest.json"
    m = json.loads(mpath.read_text())
    assert m["artifacts"]["decoder"]["outputs"][0]["shape"] == [1, 1, m["decoder"]["vocab_size"]]
    m["artifacts"]["decoder"]["outputs"][0]["shape"] = [1, "sequence_length", m["decoder"]["vocab_size"]]
    mpath.write_text(json.dumps(m))
    with pytest.raises(BuildError, match=r"decoder.onnx: decoder logits \[1, 'sequence_length', \d+\], this runtime "
                                         r"needs \[1, 1, V\]"):
        load_build(build_copy, verify=False)
