"""Damaged inputs that used to crash, each a clear error (what is wrong and what to do), exit 1, nothing changed
an `.npy` artifact cut short after its header (re-signed in the manifest), a junk `--llm` GGUF, and a TUM index
whose stamps go backwards."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from formats.files import sha256_file
from runtime.artifacts.manifest import BuildError, load_build
from runtime.artifacts.npy import NpyArtifactError, check_npy
from runtime.cli import main as cli_main
from runtime.errors import RecordingError
from runtime.sources.tum import TumFolder
from tests import fuzzing
from tests.conftest import DATA, REPO


def cut_and_resign(build: Path, name: str, keep_bytes: int) -> Path:
    """Cut `name` to `keep_bytes` and write its new sha256 into the manifest (the hash check passes)."""
    victim = build / name
    victim.write_bytes(victim.read_bytes()[:keep_bytes])
    mpath = build / "manifest.json"
    m = json.loads(mpath.read_text())
    entry = next(e for e in m["artifacts"].values() if e.get("path") == name)
    entry["sha256"] = sha256_file(victim)
    mpath.write_text(json.dumps(m, indent=2))
    return victim


@pytest.fixture()
def short_table(tiny_build: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "tiny"
    shutil.copytree(tiny_build, copy)
    size = (copy / "embed_tokens.npy").stat().st_size
    cut_and_resign(copy, "embed_tokens.npy", size - 4096)
    return copy


def test_a_cut_npy_fails_verify_and_the_run_naming_the_file(short_table: Path, tmp_path: Path, capsys) -> None:
    before = fuzzing.snapshot(short_table)
    with pytest.raises(BuildError, match=r"embed_tokens\.npy: is cut short: .* needs .*; re-export the build"):
        load_build(short_table)
    assert cli_main(["verify", str(short_table)]) == 1
    out = capsys.readouterr().out
    assert "embed_tokens" in out and "FAIL" in out and "cut short" in out
    runs = tmp_path / "runs"
    run = subprocess.run([sys.executable, "-m", "runtime.cli", "run", "--build", str(short_table), "--source",
                          str(DATA / "static"), "--dry-run", "--runs-dir", str(runs)],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert run.returncode == 1, run.stderr[-2000:]
    assert "embed_tokens.npy: is cut short" in run.stderr and "re-export the build" in run.stderr
    assert "Traceback" not in run.stderr and not runs.exists()
    assert fuzzing.snapshot(short_table) == before


def test_npy_check_on_header_and_size_cases(tmp_path: Path) -> None:
    good = tmp_path / "a.npy"
    np.save(good, np.arange(12, dtype=np.float32).reshape(3, 4))
    assert check_npy(good) == ((3, 4), np.dtype(np.float32))
    data = good.read_bytes()
    for name, payload, why in [("short.npy", data[:-1], "cut short"), ("long.npy", data + b"\0", "trailing bytes"),
                               ("junk.npy", b"\x93NUMPY\x01\x00" + os.urandom(40), "not a readable .npy"),
                               ("empty.npy", b"", "not a readable .npy")]:
        p = tmp_path / name
        p.write_bytes(payload)
        with pytest.raises(NpyArtifactError, match=why) as err:
            check_npy(p)
        assert name in str(err.value) and "re-export the build" in str(err.value)
        assert p.read_bytes() == payload


def test_fuzz_npy_artifact_cut_anywhere_is_a_clear_error(tiny_build: Path, tmp_path: Path) -> None:
    """Fuzz suite case: the embedding table cut at random lengths (then re-signed) is always a BuildError."""
    copy = tmp_path / "tiny"
    shutil.copytree(tiny_build, copy)
    original = (copy / "embed_tokens.npy").read_bytes()
    manifest = (copy / "manifest.json").read_text()
    failures = []
    for seed, rng in fuzzing.rngs("npy", cases=min(fuzzing.CASES, 20)):
        keep = rng.randrange(0, len(original))
        cut_and_resign(copy, "embed_tokens.npy", keep)
        try:
            load_build(copy)
            failures.append(f"{seed}: cut to {keep} bytes passed")
        except BuildError as exc:
            if "embed_tokens.npy" not in str(exc) or "re-export" not in str(exc):
                failures.append(f"{seed}: {exc}")
        except Exception as exc:  # the property: nothing but the project's error
            failures.append(f"{seed}: {type(exc).__name__}: {exc}")
        (copy / "embed_tokens.npy").write_bytes(original)
        (copy / "manifest.json").write_text(manifest)
    assert not failures, "\n".join(failures[:10])


def test_junk_gguf_is_refused_before_the_tokenizer_loader(tmp_path: Path, capsys) -> None:
    pytest.importorskip("torch", reason="dynam3d export needs the [export] extra")
    pytest.importorskip("gguf", reason="dynam3d export needs the [export] extra")
    from export.errors import ExportError
    from export.pipeline import export_build

    failures = []
    for seed, rng in fuzzing.rngs("gguf", cases=min(fuzzing.CASES, 10)):
        junk = tmp_path / "junk.gguf"
        version = (3).to_bytes(4, "little") if rng.random() < 0.5 else b""  # past the version check, or not
        junk.write_bytes(b"GGUF" + version + rng.randbytes(rng.randrange(0, 5000)))
        try:
            export_build(preset="tiny", out=tmp_path / "out", llm=junk)
            failures.append(f"{seed}: exported")
        except ExportError as exc:
            if "junk.gguf" not in str(exc) or "pass a Llama-architecture .gguf" not in str(exc):
                failures.append(f"{seed}: {exc}")
        except Exception as exc:  # the property: nothing but the project's error
            failures.append(f"{seed}: {type(exc).__name__}: {exc}")
        assert sorted(p.name for p in tmp_path.iterdir()) == ["junk.gguf"]  # no build, no partial folder
    assert not failures, "\n".join(failures[:10])
    assert cli_main(["export", "--preset", "tiny", "--llm", str(junk), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert "dynam3d export: error:" in err and "junk.gguf" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def _tum_copy(tmp_path: Path) -> Path:
    root = tmp_path / "tum"
    shutil.copytree(DATA / "static", root)
    return root


def test_tum_stamps_going_backwards_name_the_line(tmp_path: Path) -> None:
    root = _tum_copy(tmp_path)
    lines = (root / "rgb.txt").read_text().splitlines()
    body = [i for i, x in enumerate(lines) if x and not x.startswith("#")]
    a, b = body[2], body[3]
    lines[a], lines[b] = lines[b], lines[a]  # the 4th frame listed before the 3rd
    (root / "rgb.txt").write_text("\n".join(lines) + "\n")
    before = fuzzing.snapshot(root)
    with pytest.raises(RecordingError) as err:
        TumFolder(root)
    msg = str(err.value)
    assert f"rgb.txt:{b + 1}:" in msg and f"before line {a + 1}" in msg and "sort the file by timestamp" in msg
    out = subprocess.run([sys.executable, "-m", "runtime.cli", "replay", str(root)], cwd=REPO, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 1 and f"rgb.txt:{b + 1}:" in out.stderr and "Traceback" not in out.stderr
    assert fuzzing.snapshot(root) == before


def test_fuzz_tum_index_shuffled_lines(tmp_path: Path) -> None:
    """Fuzz suite case: any two frame lines of rgb.txt swapped is refused naming a line (or, when equal, read)."""
    root = _tum_copy(tmp_path)
    original = (root / "rgb.txt").read_text()
    lines = original.splitlines()
    body = [i for i, x in enumerate(lines) if x and not x.startswith("#")]
    failures = []
    for seed, rng in fuzzing.rngs("tum-order", cases=min(fuzzing.CASES, 20)):
        i, j = sorted(rng.sample(body, 2))
        shuffled = list(lines)
        shuffled[i], shuffled[j] = shuffled[j], shuffled[i]
        (root / "rgb.txt").write_text("\n".join(shuffled) + "\n")
        try:
            TumFolder(root)
            failures.append(f"{seed}: lines {i + 1} and {j + 1} swapped, read silently")
        except RecordingError as exc:
            if "rgb.txt:" not in str(exc) or "sort the file" not in str(exc):
                failures.append(f"{seed}: {exc}")
        except Exception as exc:
            failures.append(f"{seed}: {type(exc).__name__}: {exc}")
    (root / "rgb.txt").write_text(original)
    assert not failures, "\n".join(failures[:10])


def test_fuzz_blank_instruction_is_a_usage_error(capsys) -> None:
    """Fuzz suite case: any instruction of only whitespace is refused by the parser (exit 2), naming the flag."""
    for seed, rng in fuzzing.rngs("instruction", cases=min(fuzzing.CASES, 20)):
        text = "".join(rng.choice(" \t\n\r\x0b\x0c\u00a0\u2003") for _ in range(rng.randrange(0, 6)))
        with pytest.raises(SystemExit) as exit_:
            cli_main(["run", "--build", "build/none", "--source", "sim", "--instruction", text])
        assert exit_.value.code == 2, seed
        assert "--instruction" in capsys.readouterr().err, seed
