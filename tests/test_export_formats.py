"""The artifact x precision x provider table (runtime/artifacts/formats.json) drives export --help, the validation of
--quant/--providers, the runtime's providers per artifact and the README table; the install extras never pull both
onnxruntime wheels (issue 20)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from export.errors import ExportError
from export.formats import group_row, help_text, plan
from runtime.artifacts import formats
from runtime.artifacts.sessions import SessionFactory, available_providers
from runtime.cli import main as cli_main
from runtime.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]
CONTRACT = ["memory_clip", "instance_encoder", "zone_encoder", "merge_discriminator", "vlm_vision",
            "patch_position_head", "instance_head", "zone_head", "embed_tokens", "decoder"]


def test_every_cell_is_defined_and_export_agrees_with_the_runtime_reading() -> None:
    t = formats.table()
    assert sorted(a for g in t["groups"].values() for a in g["artifacts"]) == sorted(CONTRACT)
    for group in t["groups"]:
        for quant in t["precisions"]:
            for p in t["providers"]:
                c = formats.cell(group, quant, p)
                assert c["recipe"] in t["recipes"] and c["produces"]
                if c["refused"]:
                    with pytest.raises(ExportError, match=str(t["groups"][group]["title"])):
                        group_row(group, quant, [p])
                else:
                    row = group_row(group, quant, [p])
                    assert (row["recipe"], row["target"]) == (c["recipe"], p) and p in row["runs_on"]


def test_refusals_say_why() -> None:
    assert "TensorRT" in formats.cell("decoder", "fp16", "tensorrt")["refused"]
    assert "CPU kernels only" in formats.cell("towers", "int8", "cuda")["refused"]
    with pytest.raises(ExportError, match=r"CLIP towers.*MatMulInteger.*add cpu \(--providers cuda,cpu\)"):
        plan("int8", ["cuda"])
    mixed = plan("int8", ["cuda", "cpu"])  # the towers go to the CPU that is listed, the decoder stays on cuda
    assert (mixed["memory_clip"]["target"], mixed["decoder"]["target"]) == ("cpu", "cuda")
    assert mixed["memory_clip"]["runs_on"] == ["cpu"]
    gpu = plan("int4", ["cuda"])
    assert gpu["decoder"]["recipe"] == "fp16+nbits4" and gpu["memory_clip"]["recipe"] == "fp16"
    assert plan("int4", ["cpu"])["decoder"]["recipe"] == "nbits4"


def test_readme_table_is_the_generated_one() -> None:
    readme = (REPO / "README.md").read_text()
    assert formats.markdown_table() in readme, "regenerate it: python -m runtime.artifacts.formats"


def test_export_help_shows_the_table(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        cli_main(["export", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert help_text().splitlines()[1].strip() in out
    assert "{fp32,fp16,int8,int4}" in out and "tensorrt=-" in out and "cuda=fp16+nbits4" in out


def test_refused_export_is_a_clear_error_and_writes_nothing(tmp_path: Path, capsys) -> None:
    out = tmp_path / "b"
    assert cli_main(["export", "--preset", "tiny", "--quant", "int8", "--providers", "cuda", "--out", str(out)]) == 1
    assert "--quant int8 --providers cuda" in capsys.readouterr().err
    assert cli_main(["export", "--preset", "tiny", "--providers", "cuda,opencl", "--out", str(out)]) == 1
    assert "unknown ['opencl']" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


class _Build:
    def __init__(self, manifest: dict) -> None:
        self.manifest = manifest


def test_runtime_keeps_each_artifact_on_the_providers_its_row_allows() -> None:
    gpu = _Build({"quant": "int4", "formats": plan("int4", ["cuda"])})
    assert formats.allowed_providers(gpu, "decoder", ["tensorrt", "cuda", "cpu"]) == ["cuda", "cpu"]
    with pytest.raises(ConfigError, match=r"'decoder'.*tensorrt: the decoder's KV cache.*add one of"):
        formats.allowed_providers(gpu, "decoder", ["tensorrt"])
    old = _Build({"quant": "int8"})  # a build from before the table: made for the CPU
    assert formats.build_format(old, "memory_clip")["recipe"] == "int8-dynamic"
    with pytest.raises(ConfigError, match="memory_clip.*int8-dynamic.*cuda: dynamic int8"):
        formats.allowed_providers(old, "memory_clip", ["cuda"])
    assert formats.allowed_providers(old, "tokenizer", ["cuda"]) == ["cuda"]


def test_a_missing_gpu_provider_is_an_error_with_the_fix_unless_cpu_is_listed(tmp_path: Path) -> None:
    import onnxruntime as ort

    if "CUDAExecutionProvider" in ort.get_available_providers():
        assert available_providers(["cuda"]) == ["cuda"]
        return
    with pytest.raises(ConfigError, match=r"'cuda'.*not in this onnxruntime build.*dynam3d-edge\[gpu\].*CUDA 12"):
        SessionFactory(_Build({}), providers=("cuda",))
    assert available_providers(["cuda", "cpu"]) == ["cpu"]


def test_install_extras_never_pull_both_onnxruntime_wheels() -> None:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]

    def ort_names(reqs: list[str]) -> set[str]:
        return {r.split("[")[0].split(">")[0].split("=")[0].strip() for r in reqs if r.startswith("onnxruntime")}

    assert ort_names(project["dependencies"]) == set(), "the runtime depends on neither ORT wheel directly"
    assert ort_names(extras["cpu"]) == {"onnxruntime"} and ort_names(extras["gpu"]) == {"onnxruntime-gpu"}
    for name, reqs in extras.items():
        pulled = ort_names(reqs) | {w for r in reqs if r.startswith("dynam3d-edge[")
                                    for e in r.split("[")[1].rstrip("]").split(",") for w in ort_names(extras[e])}
        assert len(pulled) <= 1, f"extra {name} pulls {pulled}"
    assert "cpu" in extras["dev"][0] and "gpu" not in extras["dev"][0]
