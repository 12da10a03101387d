"""The build cache is keyed on the export code: an edit to any file the export runs invalidates a cached build."""

from __future__ import annotations

from pathlib import Path

from tools.build_cache import EXPORT_CODE_DIRS, export_code_fingerprint


def _tree(root: Path) -> None:
    for folder in EXPORT_CODE_DIRS:
        (root / folder).mkdir(parents=True)
        (root / folder / "a.py").write_text(f"# {folder}\n")
    (root / "runtime").mkdir()
    (root / "runtime" / "r.py").write_text("x = 1\n")


def test_fingerprint_follows_every_export_folder_and_nothing_else(tmp_path: Path) -> None:
    _tree(tmp_path)
    first = export_code_fingerprint(tmp_path)
    assert export_code_fingerprint(tmp_path) == first
    (tmp_path / "runtime" / "r.py").write_text("x = 2\n")  # the runtime only reads builds
    assert export_code_fingerprint(tmp_path) == first
    seen = {first}
    for folder in EXPORT_CODE_DIRS:
        (tmp_path / folder / "a.py").write_text(f"# {folder} changed\n")
        seen.add(export_code_fingerprint(tmp_path))
    (tmp_path / "export" / "new.py").write_text("")
    seen.add(export_code_fingerprint(tmp_path))
    assert len(seen) == len(EXPORT_CODE_DIRS) + 2


def test_the_suite_s_tiny_build_carries_the_current_fingerprint(tiny_build: Path) -> None:
    stamp = tiny_build.parent / f"{tiny_build.name}.export-code.sha256"
    assert stamp.read_text().strip() == export_code_fingerprint()


def test_stamp_matches_only_an_entry_stamped_by_the_current_export_code(tiny_build: Path, tmp_path: Path) -> None:
    from tools.build_cache import stamp_matches

    assert stamp_matches("tiny", "fp32", cache_dir=tiny_build.parent)
    assert not stamp_matches("tiny", "fp32", cache_dir=tmp_path)  # no entry at all
    (tmp_path / "tiny-fp32.export-code.sha256").write_text("0" * 64 + "\n")  # left by other export code
    assert not stamp_matches("tiny", "fp32", cache_dir=tmp_path)
    (tmp_path / "tiny-fp32.export-code.sha256").write_text(export_code_fingerprint() + "\n")
    assert stamp_matches("tiny", "fp32", cache_dir=tmp_path)
