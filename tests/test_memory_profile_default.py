"""The default compat profile follows the build's weights, and the commands say which one they use."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import pytest

import runtime.compat as compat
from formats import weights
from runtime.artifacts.manifest import Build, BuildError, load_build
from runtime.compat import REFERENCE_WARNING, announce_compat, get_compat


@pytest.mark.parametrize(
    ("sources", "weights_name", "profile"),
    [
        ({"vln_ckpt": "ckpt.iter1.pth", "dynam3d_ckpt": "dynam3d.pth"}, "vln-checkpoint", "reference"),
        ({"dynam3d_ckpt": "dynam3d.pth", "vln_ckpt": None}, "pretraining-checkpoint", "paper"),
        ({}, "random-init", "paper"),
    ],
)
def test_weights_source_and_default_profile(sources, weights_name, profile) -> None:
    assert weights.weights_source_of(sources) == weights_name
    assert weights.default_compat_for(weights_name) == profile


def test_manifest_without_weights_source_follows_its_export_args() -> None:
    """Old manifests recorded 'reference' whatever the weights were; the runtime derives the default instead."""
    old_random = Build(Path("."), {"profile": "reference", "export_args": {"vln_ckpt": None, "dynam3d_ckpt": None}})
    old_vln = Build(Path("."), {"profile": "reference", "export_args": {"vln_ckpt": "/w/ckpt.iter9.pth"}})
    assert (old_random.weights_source, old_random.compat) == ("random-init", "paper")
    assert (old_vln.weights_source, old_vln.compat) == ("vln-checkpoint", "reference")
    explicit = Build(Path("."), {"profile": "reference", "weights_source": "random-init"})
    assert explicit.compat == "reference"  # exported with --compat reference: the recorded choice wins


def test_tiny_build_defaults_to_paper(tiny_build: Path) -> None:
    b = load_build(tiny_build)
    assert b.weights_source == "random-init" and b.compat == "paper"


def test_runtime_reads_the_recorded_weights_source(tiny_build: Path, tmp_path: Path) -> None:
    """The runtime reads `weights_source` from the manifest (an edit, so the test needs no second export); the
    profile stays the one the ONNX files were exported with, which the build-facts check holds the manifest to."""
    copy = tmp_path / "tiny"
    shutil.copytree(tiny_build, copy)
    m = json.loads((copy / "manifest.json").read_text())
    m["weights_source"] = "vln-checkpoint"
    (copy / "manifest.json").write_text(json.dumps(m))
    b = load_build(copy)
    assert b.weights_source == "vln-checkpoint" and b.compat == "paper"


def test_manifest_profile_edit_is_refused_against_the_onnx_metadata(tiny_build: Path, tmp_path: Path) -> None:
    copy = tmp_path / "tiny"
    shutil.copytree(tiny_build, copy)
    m = json.loads((copy / "manifest.json").read_text())
    m["profile"] = "reference"
    (copy / "manifest.json").write_text(json.dumps(m))
    before = (copy / "manifest.json").read_bytes()
    with pytest.raises(BuildError, match="profile is 'reference' but .*exported as 'paper'"):
        load_build(copy)
    assert (copy / "manifest.json").read_bytes() == before


def test_announce_prints_profile_and_warns_once_in_reference(caplog, monkeypatch) -> None:
    monkeypatch.setattr(compat, "_warned", set())
    lines: list[str] = []
    with caplog.at_level(logging.WARNING, logger="runtime.compat"):
        announce_compat(get_compat("paper"), "the build's default for random-init weights", lines.append)
        assert lines == ["compat profile: paper (the build's default for random-init weights)"]
        assert REFERENCE_WARNING not in caplog.text
        announce_compat(get_compat("reference"), "--compat", lines.append)
        announce_compat(get_compat("reference"), "--compat", lines.append)
    assert lines[1:] == ["compat profile: reference (--compat)"] * 2
    assert caplog.text.count("first image row") == 1
