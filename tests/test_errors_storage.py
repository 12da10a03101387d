"""Full disks and paths of the wrong kind: the previous file intact, no temporary file left, the message names the
file; stale temporary files of killed saves are removed on the next save."""

from __future__ import annotations

import errno
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from runtime import atomic_io, cli
from runtime.errors import EXIT_ERROR, EXIT_USAGE, StorageError
from runtime.memory import Memory, MemoryConfig
from runtime.sources.mcap_recording import McapRecording, McapWriter
from tests.conftest import DATA
from tests.test_memory_support import OracleNetworks, cell_labels, make_frame, onehot_features, pose_looking, room_boxes


def _memory(frames: int) -> Memory:
    mem = Memory(OracleNetworks(16), "paper", MemoryConfig(feature_dim=16))
    for i in range(frames):
        frame = make_frame(room_boxes(), pose_looking(0.2 * i, 0, 1.0, yaw=math.pi / 2 * i, pitch_down=0.3), i)
        labels = cell_labels(frame)
        mem.update(frame, onehot_features(labels, 16), labels)
    return mem


def _disk_full(monkeypatch, code: int = errno.ENOSPC) -> None:
    def full(fd):
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(atomic_io.os, "fsync", full)


@pytest.mark.parametrize("code, fix", [(errno.ENOSPC, "free space"), (errno.EFBIG, "this large")])
def test_full_disk_keeps_the_previous_map(tmp_path, monkeypatch, code, fix):
    path = _memory(2).save(tmp_path / "map.d3m")
    before = path.read_bytes()
    bigger = _memory(4)
    _disk_full(monkeypatch, code)
    with pytest.raises(StorageError) as exc:
        bigger.save(path)
    msg = str(exc.value)
    assert str(path) in msg and "MB" in msg and fix in msg and "previous file is unchanged" in msg
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.d3m"], "no temporary file left"


def test_full_disk_on_replace(tmp_path, monkeypatch):
    path = _memory(2).save(tmp_path / "map.d3m")
    before = path.read_bytes()

    def replace(a, b):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(atomic_io.os, "replace", replace)
    with pytest.raises(StorageError, match="map.d3m"):
        _memory(3).save(path)
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["map.d3m"]


def test_stale_temp_of_a_dead_process_is_removed_on_next_save(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead_pid = int(dead.stdout)
    stale = tmp_path / f".map.d3m.tmp-{dead_pid}"
    stale.write_bytes(b"half a map")
    alive = tmp_path / f".map.d3m.tmp-{os.getppid()}"  # another process still writing: left alone
    alive.write_bytes(b"in progress")
    other = tmp_path / f".other.d3m.tmp-{dead_pid}"  # another file's temp: not this save's business
    other.write_bytes(b"x")
    _memory(1).save(tmp_path / "map.d3m")
    assert not stale.exists() and alive.exists() and other.exists()


@pytest.mark.parametrize("kind", ["folder", "parent-is-file"])
def test_save_to_a_path_of_the_wrong_kind(tmp_path, kind):
    if kind == "folder":
        target = tmp_path / "map.d3m"
        target.mkdir()
        needle = "is a folder"
    else:
        (tmp_path / "afile").write_text("x")
        target = tmp_path / "afile" / "map.d3m"
        needle = "is a file, not a folder"
    with pytest.raises(StorageError, match=needle):
        _memory(1).save(target)


def test_memory_png_to_a_folder(tmp_path, capsys):
    path = _memory(1).save(tmp_path / "map.d3m")
    png = tmp_path / "top"
    png.mkdir()
    assert cli.main(["memory", "inspect", str(path), "--png", str(png)]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert "is a folder" in err and str(png) in err and list(png.iterdir()) == []


def test_runs_dir_that_is_a_file_is_a_usage_error(tmp_path, capsys):
    runs = tmp_path / "runs"
    runs.write_text("not a folder")
    with pytest.raises(SystemExit) as exc:
        cli.main(["run", "--build", "b", "--runs-dir", str(runs)])
    assert exc.value.code == EXIT_USAGE and "is a file, not a folder" in capsys.readouterr().err
    assert runs.read_text() == "not a folder"


def test_export_tum_out_is_a_file(tmp_path, capsys):
    rec = tmp_path / "r.mcap"
    out = tmp_path / "out"
    out.write_text("keep me")
    assert cli.main(["export-tum", str(rec), "--out", str(out)]) == EXIT_ERROR
    assert "is a file" in capsys.readouterr().err and out.read_text() == "keep me"


@pytest.fixture(scope="module")
def short_mcap(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "r.mcap"
    assert cli.main(["record", "--source", str(DATA / "static"), "--frames", "5", "--out", str(path)]) == 0
    return path


def test_export_tum_full_disk_changes_nothing(short_mcap, tmp_path, monkeypatch, capsys):
    out = tmp_path / "tum"
    assert cli.main(["export-tum", str(short_mcap), "--out", str(out)]) == 0
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    from runtime.sources import tum

    calls = {"n": 0}
    real = tum.write_rgb

    def write_rgb(path, rgb):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        real(path, rgb)

    monkeypatch.setattr(tum, "write_rgb", write_rgb)
    assert cli.main(["export-tum", str(short_mcap), "--out", str(out), "--force"]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert "--out" in err and str(out) in err and "No space left" in err and "Traceback" not in err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before, "the previous export is intact"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tum"], "no temporary folder left"


def test_record_full_disk_names_the_file_and_keeps_what_was_recorded(tmp_path, monkeypatch, capsys):
    out = tmp_path / "r.mcap"
    real = McapWriter.write_frame

    def write_frame(self, frame):
        if self.count == 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        real(self, frame)

    monkeypatch.setattr(McapWriter, "write_frame", write_frame)
    assert cli.main(["record", "--source", str(DATA / "static"), "--out", str(out)]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert str(out) in err and "after 3 frames" in err and "Traceback" not in err
    with McapRecording(out) as rec:
        assert sum(1 for _ in rec) == 3
