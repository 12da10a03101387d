"""`dynam3d export` refuses bad requests up front and never leaves a half-written build that looks complete."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("torch", reason="needs the [export] extra")

import export.pipeline as pipeline
from export.errors import ExportError
from runtime.cli import main as cli_main

pytestmark = pytest.mark.slow  # each test exports whole builds with torch


def test_existing_output_is_refused_without_force(tmp_path: Path, capsys) -> None:
    out = tmp_path / "b"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert cli_main(["export", "--preset", "tiny", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "already exists" in err and "--force" in err
    assert (out / "keep.txt").read_text() == "mine"


def test_bad_arguments_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(ExportError, match="unknown --quant 'int3'"):
        pipeline.export_build("tiny", tmp_path / "x", quant="int3")
    with pytest.raises(ExportError, match="unknown preset 'huge'"):
        pipeline.export_build("huge", tmp_path / "x")
    with pytest.raises(ExportError, match="does not exist"):
        pipeline.export_build("tiny", tmp_path / "x", dynam3d_ckpt=tmp_path / "missing.pth")
    with pytest.raises(ExportError, match="needs real checkpoints.*--random-init"):
        pipeline.export_build("paper", tmp_path / "x")
    bad = tmp_path / "fastsam.onnx"
    bad.write_bytes(b"\x00garbage")
    with pytest.raises(ExportError, match="fastsam"):
        pipeline.export_build("tiny", tmp_path / "x", fastsam_onnx=bad)
    assert not (tmp_path / "x").exists()


def test_failure_halfway_leaves_no_build(tmp_path: Path, monkeypatch) -> None:
    real_specs = pipeline._artifact_specs

    def two_then_fail(m, preset, rng):
        specs = real_specs(m, preset, rng)[3:5]  # the discriminator exports fine, then the next one blows up
        specs[1] = dict(specs[1], module=None)
        return specs

    monkeypatch.setattr(pipeline, "_artifact_specs", two_then_fail)
    out = tmp_path / "half"
    with pytest.raises(AttributeError):
        pipeline.export_build("tiny", out)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []  # the temporary folder is gone too


def test_failure_with_force_keeps_the_previous_build(tmp_path: Path, monkeypatch) -> None:
    out = tmp_path / "prev"
    out.mkdir()
    (out / "manifest.json").write_text("{}")
    monkeypatch.setattr(pipeline, "_artifact_specs", lambda m, p, r: [dict(name="broken", module=None)])
    with pytest.raises(KeyError):
        pipeline.export_build("tiny", out, force=True)
    assert (out / "manifest.json").read_text() == "{}"


def test_tiny_int4_export_from_scratch_through_the_cli(tmp_path: Path, capsys) -> None:
    from runtime.artifacts.manifest import load_build

    out = tmp_path / "tiny-int4"
    assert cli_main(["export", "--preset", "tiny", "--quant", "int4", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    lines = [ln for ln in printed.splitlines() if ln.startswith("[")]
    assert len(lines) == 11 and "decoder" in lines[-1] and "int4_vs_fp32" in lines[-1]
    assert "total" in printed and str(out) in printed
    b = load_build(out)
    assert b.quant == "int4"
    import onnx

    ops = {n.op_type for n in onnx.load(str(b.path("decoder"))).graph.node}
    assert "MatMulNBits" in ops
    clip_ops = {n.op_type for n in onnx.load(str(b.path("memory_clip"))).graph.node}
    assert "MatMulInteger" in clip_ops or "DynamicQuantizeMatMul" in clip_ops
    par = b.artifact("decoder")["parity"]
    assert par["fp32_vs_torch"]["max_abs_logit_err"] < 1e-3
    assert 0.0 < par["int4_vs_fp32"]["mean_rel_logit_err"] < 1.0
    assert b.artifact("instance_encoder")["parity"]["max_abs_err"] < 1e-4
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp folder left
    assert cli_main(["verify", str(out)]) == 0


def _fake_yolo_seg(path: Path, channels: int) -> Path:
    """A small graph with YOLOv8-seg's I/O layout (not FastSAM's weights): images -> output0, output1."""
    import torch

    from export.onnx_io import export_module

    class Seg(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.head = torch.nn.Conv2d(3, channels, 8, stride=8)
            self.proto = torch.nn.Conv2d(3, 32, 4, stride=4)

        def forward(self, images):
            return self.head(images).flatten(2), self.proto(images)

    return export_module(Seg(), (torch.zeros(1, 3, 64, 64),), path, ["images"], ["output0", "output1"], {})


def test_fastsam_signature_is_checked(tmp_path: Path) -> None:
    from export.fastsam import check_fastsam

    good = check_fastsam(_fake_yolo_seg(tmp_path / "ok.onnx", 37))
    assert good["outputs"][0]["shape"] == [1, 37, 64] and good["outputs"][1]["shape"] == [1, 32, 16, 16]
    with pytest.raises(ExportError, match=r"output0 must be \[1,37,A\].*one-class"):
        check_fastsam(_fake_yolo_seg(tmp_path / "coco.onnx", 116))  # an 80-class yolov8-seg, not FastSAM
