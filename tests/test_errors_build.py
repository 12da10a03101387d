"""A hand-edited or wrongly typed manifest is refused by `dynam3d verify` and at load, naming the key; the facts the
runtime relies on are checked against the ONNX files' own signatures and metadata."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from runtime import cli
from runtime.artifacts.manifest import BuildError, load_build
from runtime.errors import EXIT_ERROR, EXIT_OK


@pytest.fixture()
def build(tiny_build, tmp_path) -> Path:
    """The tiny build's files linked into a fresh folder with its own copy of manifest.json."""
    root = tmp_path / "tiny"
    root.mkdir()
    for f in tiny_build.iterdir():
        if f.name == "manifest.json":
            (root / f.name).write_text(f.read_text())
        else:
            (root / f.name).symlink_to(f)
    return root


def _edit(root: Path, fn) -> bytes:
    m = json.loads((root / "manifest.json").read_text())
    fn(m)
    (root / "manifest.json").write_text(json.dumps(m))
    return (root / "manifest.json").read_bytes()


def test_untouched_build_verifies(build, capsys):
    assert cli.main(["verify", str(build)]) == EXIT_OK
    assert "build facts" in capsys.readouterr().out


def _set(path: str, value):
    def fn(m):
        *head, last = path.split(".")
        d = m
        for k in head:
            d = d[int(k)] if isinstance(d, list) else d[k]
        d[last] = value
    return fn


def _drop(path: str):
    def fn(m):
        *head, last = path.split(".")
        d = m
        for k in head:
            d = d[k]
        del d[last]
    return fn


@pytest.mark.parametrize("edit, needle", [
    (_set("feature_dim", 256), "feature_dim is 256"),
    (_set("hidden_size", 32), "hidden_size is 32"),
    (_set("preset", "demo"), "preset is 'demo'"),
    (_set("quant", "int8"), "quant is 'int8'"),
    (_set("decoder.num_layers", 4), "decoder.num_layers is 4"),
    (_set("decoder.vocab_size", 100), "decoder.vocab_size is 100"),
    (_set("decoder.eos_token_ids", "x"), "decoder.eos_token_ids must be"),
    (_set("feature_dim", "128"), "feature_dim must be a whole number"),
    (_set("feature_dim", 128.5), "feature_dim must be a whole number"),
    (_set("artifacts", ["memory_clip"]), "artifacts must be an object"),
    (_set("artifacts.instance_encoder.inputs", "features"), "artifacts.instance_encoder.inputs must be"),
    (_set("artifacts.instance_encoder.inputs.0.shape", 7), "artifacts.instance_encoder.inputs must be"),
    (_set("artifacts.decoder.outputs.0.shape", {"b": 1}), "artifacts.decoder.outputs must be"),
    (_set("artifacts.zone_encoder.inputs.0.dtype", 1), "artifacts.zone_encoder.inputs must be"),
    (_set("artifacts.zone_head.size_bytes", [1]), "artifacts.zone_head.size_bytes must be a whole number"),
    (_drop("artifacts.instance_encoder.parity.min_cosine"), "instance_encoder.parity lacks a number 'min_cosine'"),
    (_set("artifacts.decoder.parity.prompts", None), "decoder.parity lacks a number 'prompts'"),
    (_set("decoder", []), "decoder must be an object"),
])
def test_edited_manifest_is_refused_naming_the_key(build, capsys, edit, needle):
    written = _edit(build, edit)
    rc = cli.main(["verify", str(build)])
    captured = capsys.readouterr()
    assert rc == EXIT_ERROR
    assert needle in captured.out + captured.err and "Traceback" not in captured.err
    with pytest.raises(BuildError, match="manifest.json"):
        load_build(build)
    assert (build / "manifest.json").read_bytes() == written, "verify changes nothing"


def test_manifest_that_is_not_an_object(build, capsys):
    (build / "manifest.json").write_text("[1, 2]")
    assert cli.main(["verify", str(build)]) == EXIT_ERROR
    assert "must be a JSON object" in capsys.readouterr().err
